"""The mathematics of the shapes of MATH.md section 8 (issue 13): general form, halfspace,
ellipsoid, cylinder, pointing (fixed and moving direction) and speed.

Every shape on every manifold it supports: finite differences of ``g`` and ``h`` along the flow
``xi' = a0 + B u`` (random constant ``u``, hundreds of random states and times) match ``gdot`` and
``phi0.u + phi1``; the general form applied to the paper's ball reproduces ``rows.cbf_rows``; the
singular components are where ``B^T c = 0`` and on the side of ``C`` they claim.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest
from cases import MANIFOLDS, make_manifold, random_constraints, random_reference, rk4_flow

from geocbf_spec.errors import UsageError
from geocbf_spec.lie import exp_so3, hat, vee
from geocbf_spec.manifolds import Manifold, cross, dot, matvec
from geocbf_spec.rows import cbf_rows
from geocbf_spec.shapes import AmbientShape, shape_entry
from geocbf_spec.shapes.euclid import Cylinder, Ellipsoid, HalfSpace
from geocbf_spec.shapes.pointing import Pointing
from geocbf_spec.shapes.speed import Speed

FD_STEP = 1e-5
FD_RTOL = 1e-6
"""Issue 13: finite differences match to 1e-6 relative (scale max(1, |value|))."""
EXACT = 1e-12
N_STATES = 300


def _states(man: Manifold, rng: np.random.Generator, n: int, speed: float = 3.0):
    box = (np.full(3, -2.5), np.full(3, 2.5))
    q = man.random_point(rng, n, box=box)
    return q, man.random_tangent(rng, q, speed)


def _close(fd: np.ndarray, exact: np.ndarray, rtol: float = FD_RTOL) -> None:
    err = np.abs(fd - exact) / np.maximum(1.0, np.abs(exact))
    assert err.max() <= rtol, f"worst relative error {err.max():.3g}"


def check_rows_by_finite_differences(man, shape, rng, moving: bool, n: int = N_STATES) -> None:
    """``d/dt g`` and ``d/dt h`` along the flow (and time for a moving shape)."""
    q0, xi0 = _states(man, rng, n)
    u = rng.uniform(-5, 5, (n, man.input_dim))
    gamma = rng.uniform(0.5, 4.0, shape.size)
    t0: Any = rng.uniform(0.0, 5.0, n) if moving else 0.0

    def accel(t, q, xi):
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    def rows(t, q, xi):
        return shape.rows(man, t, q, xi, man.drift(q, xi), man.input_matrix(q), gamma)

    h = FD_STEP
    qp, xip = rk4_flow(man, q0, xi0, accel, t0, h, 4)
    qm, xim = rk4_flow(man, q0, xi0, accel, t0, -h, 4)
    g0, h0, phi0, phi1 = rows(t0, q0, xi0)
    gp, hp, _, _ = rows(t0 + h, qp, xip)
    gm, hm, _, _ = rows(t0 - h, qm, xim)
    k = shape.size
    assert g0.shape == h0.shape == phi1.shape == (n, k)
    assert phi0.shape == (n, k, man.input_dim)
    assert np.all(np.isfinite(phi0)) and np.all(np.isfinite(phi1))
    if shape.relative_degree == 2:
        _close((gp - gm) / (2 * h), h0 - gamma * g0)  # gdot = h - gamma g
        assert np.allclose(shape.values(man, t0, q0), g0, rtol=0.0, atol=EXACT)
    else:
        assert np.array_equal(h0, g0)
    _close((hp - hm) / (2 * h), np.einsum("nkj,nj->nk", phi0, u) + phi1)


# ------------------------------------------------------------------ random blocks
def random_halfspace(rng: np.random.Generator, k: int = 3) -> HalfSpace:
    return HalfSpace(rng.normal(size=(k, 3)) * rng.uniform(0.2, 5.0, (k, 1)), rng.normal(size=k))


def random_ellipsoid(rng: np.random.Generator, k: int = 3) -> Ellipsoid:
    return Ellipsoid(
        rng.uniform(-1, 1, (k, 3)),
        rng.uniform(0.3, 2.0, (k, 3)),
        exp_so3(rng.uniform(-3, 3, (k, 3))),
        rng.choice([-1.0, 1.0], k),
    )


def random_cylinder(rng: np.random.Generator, k: int = 3) -> Cylinder:
    return Cylinder(
        rng.uniform(-1, 1, (k, 3)),
        rng.normal(size=(k, 3)) * 3.0,
        rng.uniform(0.2, 1.5, k),
        rng.choice([-1.0, 1.0], k),
    )


def random_pointing(rng: np.random.Generator, k: int = 4, moving: bool = False) -> Pointing:
    motion = None
    if moving:  # every other constraint moves along a random S2 family
        motion = tuple(random_reference("S2", rng) if i % 2 == 0 else None for i in range(k))
    return Pointing(
        rng.normal(size=(k, 3)) * 2.0,
        rng.normal(size=(k, 3)),
        rng.uniform(0.2, 2.9, k),
        rng.choice([-1.0, 1.0], k),
        motion=motion,
    )


class AmbientBall(AmbientShape):
    """Test only: the paper's ball in the ambient form (R3/S2 ``G = -s (q - p)`` / ``s p``,
    SO3 ``G = s R_i / 2``)."""

    name: ClassVar[str] = "ambient_ball_test"

    def __init__(self, man: Manifold, centers, b, sign) -> None:
        self.man, self.centers, self.b, self.sign = man, centers, b, sign

    @property
    def size(self) -> int:
        return len(self.b)

    def ambient(self, t, q):
        s, p = self.sign, self.centers
        nd = len(self.man.point_shape)
        qb = q.reshape((*q.shape[: q.ndim - nd], 1, *q.shape[q.ndim - nd :]))
        g = s * (self.b - self.man.psi(qb, p))
        if self.man.name == "R3":
            G = -s[:, None] * (qb - p)
        elif self.man.name == "S2":
            G = np.broadcast_to(s[:, None] * p, (*g.shape, 3))
        else:
            G = np.broadcast_to(0.5 * s[:, None, None] * p, (*g.shape, 3, 3))
        z = np.zeros_like(g)
        return g, z, z, G, np.zeros_like(G)

    def hessian(self, t, q, qd):
        nd = len(self.man.point_shape)
        S = q.shape[: q.ndim - nd]
        if self.man.name == "R3":
            return -self.sign * dot(qd, qd)[..., None]
        return np.zeros((*S, self.size))  # linear in the ambient point on S2 and SO3

    def singular_components(self, man):
        return []

    def singular_distance(self, man, t, q):
        raise NotImplementedError

    def boundary_points(self, man, t, index, U):
        raise NotImplementedError

    def picture(self, man, t, names):
        return []


# ------------------------------------------------------------------ the general form
@pytest.mark.parametrize("name", MANIFOLDS)
def test_ambient_form_of_the_ball_equals_todays_rows(name):
    rng = np.random.default_rng(100 + MANIFOLDS.index(name))
    man = make_manifold(name)
    cs = random_constraints(man, rng, 5)
    q, xi = _states(man, rng, N_STATES)
    a0, B = man.drift(q, xi), man.input_matrix(q)
    want = cbf_rows(man, cs, q, xi, a0, B)
    got = AmbientBall(man, cs.centers, cs.b, cs.sign).rows(man, 0.0, q, xi, a0, B, cs.gamma)
    for w, g in zip(want, got, strict=True):
        assert g.shape == w.shape
        assert np.abs(g - w).max() <= EXACT * max(1.0, np.abs(w).max())


@pytest.mark.parametrize("name", MANIFOLDS)
def test_ambient_ball_rows_by_finite_differences(name):
    rng = np.random.default_rng(110 + MANIFOLDS.index(name))
    man = make_manifold(name)
    cs = random_constraints(man, rng, 4)
    check_rows_by_finite_differences(
        man, AmbientBall(man, cs.centers, cs.b, cs.sign), rng, moving=False
    )


def test_ambient_form_one_state_has_no_batch_axes():
    rng = np.random.default_rng(5)
    man = make_manifold("SO3")
    shape = random_pointing(rng, 3)
    q, xi = exp_so3(rng.normal(size=3)), rng.normal(size=3)
    g, h, phi0, phi1 = shape.rows(
        man, 0.0, q, xi, man.drift(q, xi), man.input_matrix(q), np.ones(3)
    )
    assert g.shape == h.shape == phi1.shape == (3,) and phi0.shape == (3, 3)
    G, Hb = shape.rows(
        man, 0.0, q[None], xi[None], man.drift(q, xi)[None], man.input_matrix(q)[None], np.ones(3)
    )[:2]
    assert np.array_equal(G[0], g) and np.array_equal(Hb[0], h)


# ------------------------------------------------------------------ R3 shapes
@pytest.mark.parametrize(
    "make", [random_halfspace, random_ellipsoid, random_cylinder], ids=lambda f: f.__name__[7:]
)
def test_r3_shape_rows_by_finite_differences(make):
    rng = np.random.default_rng(20)
    man = make_manifold("R3")
    for _ in range(3):
        check_rows_by_finite_differences(man, make(rng), rng, moving=False)


def test_halfspace_is_the_signed_distance_and_has_no_singular_set():
    man = make_manifold("R3")
    hs = HalfSpace([[0.0, 0.0, -2.0], [3.0, 4.0, 0.0]], [1.0, 10.0])
    q = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, -7.0]])
    # keep -2 z <= 1 (z >= -1/2): distance z + 1/2; keep 3x + 4y <= 10: (10 - 3x - 4y)/5
    assert np.allclose(hs.values(man, 0.0, q), [[0.5, 2.0], [-6.5, -3.0]], atol=EXACT)
    assert np.allclose(hs.normal, [[0, 0, -1], [0.6, 0.8, 0]]) and hs.sign.tolist() == [1, 1]
    assert hs.singular_components(man) == []
    assert np.isinf(hs.singular_distance(man, 0.0, q)).all()
    U = np.random.default_rng(1).random((50, 3))
    for i in range(2):
        assert np.abs(hs.values(man, 0.0, hs.boundary_points(man, 0.0, i, U))[:, i]).max() < 1e-12


def test_ellipsoid_value_gradient_and_orientation():
    man = make_manifold("R3")
    Q = exp_so3(np.array([0.0, 0.0, np.pi / 2]))  # first semi-axis along y
    el = Ellipsoid([[1.0, 0.0, 0.0]], [[2.0, 1.0, 0.5]], [Q], [1.0])
    # the tips of the semi-axes are on the surface; the centre has g = 1/2
    tips = np.array([[1.0, 2.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [1.0, 0.0, 0.0]])
    assert np.allclose(el.values(man, 0.0, tips)[:, 0], [0.0, 0.0, 0.0, 0.5], atol=EXACT)
    out = Ellipsoid([[1.0, 0.0, 0.0]], [[2.0, 1.0, 0.5]], [Q], [-1.0])
    assert np.allclose(out.values(man, 0.0, tips), -el.values(man, 0.0, tips), atol=EXACT)


def test_cylinder_ignores_the_axial_coordinate():
    man = make_manifold("R3")
    cy = Cylinder([[2.0, 1.0, 0.0]], [[0.0, 0.0, 7.0]], [0.4], [-1.0])
    q = np.array([[2.4, 1.0, -3.0], [2.0, 1.0, 9.0], [2.0, 2.0, 0.0]])
    assert np.allclose(cy.values(man, 0.0, q)[:, 0], [0.0, -0.08, 0.42])
    assert np.allclose(cy.singular_distance(man, 0.0, q)[:, 0], [0.4, 0.0, 1.0])


# ------------------------------------------------------------------ pointing
def test_pointing_covector_is_s_b_cross_RT_r():
    rng = np.random.default_rng(30)
    man = make_manifold("SO3")
    k, n = 4, N_STATES
    shape = random_pointing(rng, k)
    R = man.random_point(rng, n)
    G = shape.ambient(0.0, R)[3]
    c = man.covector(R[:, None], G)
    RTr = matvec(R.swapaxes(-1, -2)[:, None], shape.direction)
    want = shape.sign[:, None] * cross(shape.body_axis, RTr)
    assert np.abs(c - want).max() <= EXACT
    # ... and G = s r b^T is the gradient of g: <G, dR> = directional derivative
    dR = R @ hat(rng.normal(size=(n, 3)))
    fd = (shape.values(man, 0.0, R + 1e-6 * dR) - shape.values(man, 0.0, R - 1e-6 * dR)) / 2e-6
    assert np.allclose(fd, (G * dR[:, None]).sum(axis=(-2, -1)), atol=1e-8)


def test_pointing_rows_by_finite_differences():
    rng = np.random.default_rng(31)
    man = make_manifold("SO3")
    for _ in range(3):
        check_rows_by_finite_differences(man, random_pointing(rng), rng, moving=False)


def test_moving_pointing_rows_by_finite_differences_over_random_times():
    rng = np.random.default_rng(32)
    man = make_manifold("SO3")
    for _ in range(3):
        shape = random_pointing(rng, moving=True)
        assert shape.moving
        check_rows_by_finite_differences(man, shape, rng, moving=True)


def test_moving_pointing_with_a_constant_family_equals_the_fixed_one():
    from types import SimpleNamespace

    from geocbf_spec.reference import make_reference

    rng = np.random.default_rng(33)
    man = make_manifold("SO3")
    fixed = random_pointing(rng, 2)
    const = make_reference(SimpleNamespace(kind="constant", point=fixed.direction[0]))
    moving = Pointing(
        fixed.body_axis, fixed.direction, fixed.half_angle, fixed.sign, motion=(const, None)
    )
    q, xi = _states(man, rng, 50)
    a0, B = man.drift(q, xi), man.input_matrix(q)
    t = rng.uniform(0, 3, 50)
    for a, b in zip(
        fixed.rows(man, 0.0, q, xi, a0, B, np.ones(2)),
        moving.rows(man, t, q, xi, a0, B, np.ones(2)),
        strict=True,
    ):
        assert np.abs(a - b).max() <= EXACT


def test_pointing_answers_the_issue_example():
    """Issue 13: an attitude pointing the telescope at the Sun, rolled 40 deg about the
    boresight, is unsafe for a 40 deg keep-out (the attitude ball said g = +0.17)."""
    man = make_manifold("SO3")
    b, r = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    sun = Pointing([b], [r], [np.radians(40.0)], [-1.0])
    R = exp_so3(np.array([0.0, np.pi / 2, 0.0])) @ exp_so3(np.radians(40.0) * b)
    assert np.allclose(R @ b, r)
    assert sun.values(man, 0.0, R)[0] == pytest.approx(-(1.0 - np.cos(np.radians(40.0))))


@pytest.mark.parametrize("moving", [False, True])
def test_pointing_singular_components(moving):
    """On each component B^T c = 0, g has the side of C the component claims, the distance is
    0; on the anti-aligned set of a keep-outside cone phi1 = s |W x b|^2 < 0."""
    rng = np.random.default_rng(34)
    man = make_manifold("SO3")
    shape = random_pointing(rng, 4, moving=moving)
    comps = shape.singular_components(man)
    assert [(c.index, c.label) for c in comps] == [
        (i, lab) for i in range(4) for lab in ("aligned", "anti-aligned")
    ]
    m = 40
    for comp in comps:
        i, s = comp.index, shape.sign[comp.index]
        t = rng.uniform(0, 3, m) if moving else 0.0
        R = comp.sample(rng.random((m, comp.cube_dim)), t)
        assert R.shape == (m, 3, 3) and man.residual(R, np.zeros((m, 3))).max() < 1e-9
        assert comp.codim == 2 and comp.in_c == bool(s * (1 if comp.label == "aligned" else -1) > 0)
        W = rng.normal(size=(m, 3)) * 2.0
        gamma = np.full(4, 1.5)
        g, h, phi0, phi1 = shape.rows(man, t, R, W, man.drift(R, W), man.input_matrix(R), gamma)
        assert np.abs(phi0[:, i]).max() < 1e-12
        assert np.all((g[:, i] > 0) == comp.in_c)
        assert np.abs(shape.singular_distance(man, t, R)[:, i]).max() < 1e-7
        if comp.label == "anti-aligned" and shape.motion[i] is None:  # a fixed direction
            b = shape.body_axis[i]
            wxb = cross(W, b)
            assert np.allclose(phi1[:, i], s * dot(wxb, wxb), atol=1e-10)
            assert np.allclose(h[:, i], gamma[i] * g[:, i], atol=1e-10)  # gdot = 0 there


def test_pointing_boundary_distance_and_picture():
    rng = np.random.default_rng(35)
    man = make_manifold("SO3")
    shape = random_pointing(rng, 3, moving=True)
    U = rng.random((60, 3))
    for i in range(3):
        t = rng.uniform(0, 3, 60)
        R = shape.boundary_points(man, t, i, U)
        assert man.residual(R, np.zeros((60, 3))).max() < 1e-9
        assert np.abs(shape.values(man, t, R)[:, i]).max() < 1e-12
    # the distance is the angle between R b and +-r
    R = man.random_point(rng, 100)
    d = shape.singular_distance(man, 1.3, R)
    r = shape.directions(1.3)[0]
    cosang = dot(matvec(R[:, None], shape.body_axis), r)
    assert np.allclose(d, np.minimum(np.arccos(cosang), np.arccos(-cosang)), atol=1e-7)
    pics = shape.picture(man, 1.3, ("a", "b", "c"))
    assert [p.label for p in pics] == ["a", "b", "c"] and {p.kind for p in pics} == {"curve"}
    for i, p in enumerate(pics):
        P = np.stack([p.data["X"], p.data["Y"], p.data["Z"]], axis=-1)
        assert np.allclose(np.linalg.norm(P, axis=-1), 1.0)
        assert np.allclose(P @ r[i], np.cos(shape.half_angle[i]))


# ------------------------------------------------------------------ speed
@pytest.mark.parametrize("name", MANIFOLDS)
def test_speed_rows_by_finite_differences(name):
    rng = np.random.default_rng(40 + MANIFOLDS.index(name))
    man = make_manifold(name)
    shape = Speed(rng.uniform(0.5, 4.0, 3))
    check_rows_by_finite_differences(man, shape, rng, moving=False)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_speed_formulas_and_rest_component(name):
    rng = np.random.default_rng(45)
    man = make_manifold(name)
    shape = Speed([2.0, 0.5])
    q, xi = _states(man, rng, 30)
    a0, B = man.drift(q, xi), man.input_matrix(q)
    g, h, phi0, phi1 = shape.rows(man, 0.0, q, xi, a0, B, np.array([7.0, 9.0]))  # gamma ignored
    v2 = dot(xi, xi)
    assert np.allclose(g, np.stack([4.0 - v2, 0.25 - v2], -1)) and np.array_equal(g, h)
    assert np.allclose(phi0[:, 1], -2.0 * matvec(B.swapaxes(-1, -2), xi))
    assert np.allclose(phi1[:, 0], -2.0 * dot(xi, a0))
    c0, _ = shape.singular_components(man)
    assert c0.velocity_zero and c0.in_c and c0.codim == man.dim and c0.label == "rest"
    pts = c0.sample(rng.random((5, c0.cube_dim)), 0.0)
    assert man.residual(pts, np.zeros((5, 3))).max() < 1e-9
    assert shape.picture(man, 0.0, ("a", "b"))[0].kind == "none"
    assert np.isinf(shape.singular_distance(man, 0.0, q)).all()


# ------------------------------------------------------------------ singular sets of R3 shapes
def test_r3_singular_components_are_where_phi0_vanishes():
    rng = np.random.default_rng(50)
    man = make_manifold("R3")
    for shape, label, codim in (
        (random_ellipsoid(rng), "centre", 3),
        (random_cylinder(rng), "axis", 2),
    ):
        for comp in shape.singular_components(man):
            i = comp.index
            assert comp.label == label and comp.codim == codim
            assert comp.in_c == bool(shape.sign[i] > 0)
            q = comp.sample(rng.random((20, max(comp.cube_dim, 1))), 0.0)
            xi = rng.normal(size=(20, 3))
            g, _, phi0, _ = shape.rows(
                man, 0.0, q, xi, man.drift(q, xi), man.input_matrix(q), np.ones(shape.size)
            )
            assert np.abs(phi0[:, i]).max() < 1e-12
            assert np.all((g[:, i] > 0) == comp.in_c)
            assert np.abs(shape.singular_distance(man, 0.0, q)[:, i]).max() < 1e-12
        U = rng.random((40, 3))
        for i in range(shape.size):
            qb = shape.boundary_points(man, 0.0, i, U)
            assert np.abs(shape.values(man, 0.0, qb)[:, i]).max() < 1e-12


# ------------------------------------------------------------------ constructors and registry
@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: HalfSpace([[0.0, 0.0, 0.0]], [1.0]), "normal must be a nonzero"),
        (lambda: HalfSpace([[1.0, 0.0]], [1.0]), r"normal must have shape \(k, 3\)"),
        (lambda: HalfSpace([[1.0, 0.0, 0.0]], [1.0, 2.0]), "offset must have shape"),
        (lambda: HalfSpace([[np.nan, 0.0, 1.0]], [1.0]), "normal must be finite"),
        (lambda: Ellipsoid([[0, 0, 0]], [[1, 0, 1]], [np.eye(3)], [1]), "semi_axes must be > 0"),
        (lambda: Ellipsoid([[0, 0, 0]], [[1, 1, 1]], [2 * np.eye(3)], [1]), "rotation matrix"),
        (lambda: Ellipsoid([[0, 0, 0]], [[1, 1, 1]], [np.eye(3)], [0.5]), "sign must be"),
        (lambda: Cylinder([[0, 0, 0]], [[0, 0, 0]], [1.0], [1]), "axis must be a nonzero"),
        (lambda: Cylinder([[0, 0, 0]], [[0, 0, 1]], [-1.0], [1]), "radius must be > 0"),
        (
            lambda: Pointing([[0, 0, 1]], [[1, 0, 0]], [0.0], [1]),
            r"half_angle must be in \(0, pi\)",
        ),
        (lambda: Pointing([[0, 0, 1]], [[0, 0, 0]], [0.5], [1]), "direction must be a nonzero"),
        (lambda: Pointing([[0, 0, 1]], [[1, 0, 0]], [0.5], [1], motion=()), "motion must give"),
        (lambda: Speed([0.0]), "vmax must be > 0"),
        (lambda: Speed("fast"), "vmax must be numbers"),
    ],
)
def test_constructors_reject_bad_parameters(make, match):
    with pytest.raises(UsageError, match=match):
        make()


def test_pointing_motion_must_be_an_s2_reference():
    """An R3 family (not unit) as a moving direction is an error, not a wrong g."""
    from types import SimpleNamespace as M

    from geocbf_spec.reference import make_reference

    sines = make_reference(M(kind="sines", x=2.0, y=0.0, z=0.0))
    with pytest.raises(UsageError, match=r"motion\[0\] must be an S2 reference"):
        Pointing([[0, 0, 1]], [[1, 0, 0]], [0.5], [1.0], motion=(sines,))


def test_parameters_are_unit_normalised_and_read_only():
    cy = Cylinder([[0, 0, 0]], [[0, 0, 5]], [1.0], [1])
    pt = Pointing([[0, 3, 0]], [[0, 0, -2]], [0.3], [1])
    assert np.allclose(cy.axis, [[0, 0, 1]]) and np.allclose(pt.body_axis, [[0, 1, 0]])
    assert np.allclose(pt.direction, [[0, 0, -1]])
    for a in (cy.axis, cy.radius, pt.direction, pt.half_angle):
        with pytest.raises(ValueError):
            a[0] = 0.0


def test_registered_entries_build_from_spec_models():
    from types import SimpleNamespace as M

    from geocbf_spec.reference import make_reference
    from geocbf_spec.shapes import _registered  # noqa: F401  (the import registers)

    r3, so3 = make_manifold("R3"), make_manifold("SO3")
    e = shape_entry("halfspace")
    assert e.manifolds == frozenset({"R3"}) and e.cls is HalfSpace
    hs = e.build(r3, [M(normal=[0, 0, -2], offset=1.0, keep="inside")], make_reference)
    assert np.allclose(hs.offset, [0.5])
    el = shape_entry("ellipsoid").build(
        r3,
        [
            M(center=[0, 0, 1], semi_axes=[3, 2, 1], orientation_matrix=None, keep="inside"),
            M(center=[0, 0, 0], semi_axes=[1, 1, 1], orientation_matrix=np.eye(3), keep="outside"),
        ],
        make_reference,
    )
    assert el.size == 2 and el.sign.tolist() == [1.0, -1.0]
    cy = shape_entry("cylinder").build(
        r3, [M(point=[2, 1, 0], axis=[0, 0, 3], radius=0.4, keep="outside")], make_reference
    )
    assert "radius 0.4 m" in cy.describe(0)
    circle = M(kind="circle", axis=[0, 0, 1], half_angle=0.5, phase=0.0, rate=0.3)
    pt = shape_entry("pointing").build(
        so3,
        [
            M(body_axis=[0, 0, 1], direction=[1, 0, 0], half_angle=0.7, keep="outside"),
            M(body_axis=[1, 0, 0], direction=circle, half_angle=0.3, keep="inside"),
        ],
        make_reference,
    )
    assert pt.moving and pt.motion[0] is None and pt.motion[1] is not None
    assert shape_entry("pointing").manifolds == frozenset({"SO3"})
    assert "moving direction (circle)" in pt.describe(1)
    sp = shape_entry("speed").build(so3, [M(max=2.0)], make_reference)
    assert shape_entry("speed").manifolds is None and np.allclose(sp.vmax, [2.0])


def _every_block(rng: np.random.Generator):
    yield "R3", random_halfspace(rng)
    yield "R3", random_ellipsoid(rng)
    yield "R3", random_cylinder(rng)
    yield "SO3", random_pointing(rng)
    yield "SO3", random_pointing(rng, moving=True)
    for name in MANIFOLDS:
        yield name, Speed([1.0, 2.0])


def test_rows_broadcast_over_any_batch_shape_and_one_state():
    """One state (no batch axes), a flat batch and a 2-D batch give the same numbers; t may be
    a float or an array over the batch; outputs are fresh writable arrays."""
    rng = np.random.default_rng(60)
    for name, shape in _every_block(rng):
        man = make_manifold(name)
        k, n = shape.size, man.input_dim
        q, xi = _states(man, rng, 6)
        t = rng.uniform(0, 2, 6)
        gamma = rng.uniform(0.5, 2.0, k)

        def rows(q, xi, t, man=man, shape=shape, gamma=gamma):
            return shape.rows(man, t, q, xi, man.drift(q, xi), man.input_matrix(q), gamma)

        flat = rows(q, xi, t)
        grid = rows(q.reshape(2, 3, *q.shape[1:]), xi.reshape(2, 3, 3), t.reshape(2, 3))
        for a, b in zip(flat, grid, strict=True):
            assert b.shape == (2, 3, *a.shape[1:]) and np.array_equal(b.reshape(a.shape), a)
        for j in range(6):
            one = rows(q[j], xi[j], float(t[j]))
            assert one[0].shape == (k,) and one[2].shape == (k, n)
            for a, b in zip(flat, one, strict=True):
                assert np.allclose(a[j], b, rtol=0.0, atol=EXACT)
        for out in flat:
            out[...] = 0.0  # writable: the caller may scatter or scale in place
        v = shape.values(man, t, q)
        assert v.shape == (6, k) and v.flags.writeable


def test_extreme_magnitudes_are_normalised_or_rejected():
    """A huge or tiny (nonzero) normal/axis normalises exactly; a square that overflows is an
    error, not a silent inf in g."""
    hs = HalfSpace([[0.0, 0.0, 1e300], [1e-320, 0.0, 0.0]], [2e300, 1e-320])
    assert np.allclose(hs.normal, [[0, 0, 1], [1, 0, 0]]) and np.allclose(hs.offset, [2.0, 1.0])
    pt = Pointing([[1e200, 1e200, 0.0]], [[0.0, -1e-310, 0.0]], [0.5], [1.0])
    assert np.allclose(pt.body_axis, [[2**-0.5, 2**-0.5, 0]]) and np.allclose(
        pt.direction[0], [0, -1, 0]
    )
    for make in (
        lambda: Cylinder([[0, 0, 0]], [[0, 0, 1]], [1e200], [1]),
        lambda: Ellipsoid([[0, 0, 0]], [[1e-200, 1, 1]], [np.eye(3)], [1]),
        lambda: Speed([1e160]),
    ):
        with pytest.raises(UsageError, match="out of range"):
            make()


# ------------------------------------------------------------------ closed loop (invariance)
def _filtered_run(man, shape, q, xi, nominal, gamma, mu, T, dt, filtered):
    """RK4 closed loop with the one-row CBF filter ``min |u - u_nom|^2`` subject to
    ``phi0.u + phi1 + mu h^3 >= 0`` (closed form, evaluated at every stage); returns min g."""
    from geocbf_spec.integrate import rk4_step

    def control(t, q, xi):
        u = nominal(t, q, xi)
        if not filtered:
            return u
        a0, B = man.drift(q, xi), man.input_matrix(q)
        _, h, phi0, phi1 = shape.rows(man, t, q, xi, a0, B, gamma)
        p = phi0[0]
        viol = -(p @ u + phi1[0] + mu * h[0] ** 3)
        return u if viol <= 0.0 else u + viol * p / (p @ p)

    def field(t, x, y):
        qq, vv = man.from_flow(x, y)
        return man.flow(x, y, man.drift(qq, vv) + man.input_matrix(qq) @ control(t, qq, vv))

    x, y = man.to_flow(q, xi)
    min_g, t = np.inf, 0.0
    for _ in range(round(T / dt)):
        x, y = rk4_step(man, field, t, x, y, dt)
        t += dt
        qq, vv = man.from_flow(x, y)
        g = shape.rows(man, t, qq, vv, man.drift(qq, vv), man.input_matrix(qq), gamma)[0]
        min_g = min(min_g, float(g[0]))
    return min_g


def _closed_loop_cases():
    from geocbf_spec.manifolds import R3, SO3

    r3 = R3(1.5, (0.0, 0.0, -9.81))
    target = np.array([3.0, 0.5, 0.2])

    def pd_r3(t, q, v):  # gravity-compensated PD to a target beyond the constraint
        return r3.mass * (-4.0 * (q - target) - 3.0 * v) - r3.mass * r3.gravity

    yield "halfspace", r3, HalfSpace([[2.0, 0.0, 0.0]], [3.0]), np.zeros(3), pd_r3
    yield (
        "ellipsoid",
        r3,
        Ellipsoid([[0.5, 0.0, 0.0]], [[2.0, 1.0, 0.8]], [exp_so3(np.array([0, 0, 0.4]))], [1.0]),
        np.zeros(3),
        pd_r3,
    )
    yield (
        "cylinder",
        r3,
        Cylinder([[1.5, 0.3, 0.0]], [[0, 0, 1]], [0.5], [-1.0]),
        np.zeros(3),
        pd_r3,
    )
    so3 = SO3(np.diag([1.0, 1.2, 0.8]))
    Rt = exp_so3(np.array([0.0, 2.0, 0.0]))  # a slew that sweeps the body z axis through +x

    def pd_so3(t, R, W):
        return -3.0 * vee(Rt.T @ R - R.T @ Rt) / 2.0 - 2.5 * so3.J @ W + np.cross(W, so3.J @ W)

    sun = Pointing([[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.3]], [np.radians(25.0)], [-1.0])
    yield "pointing", so3, sun, np.eye(3), pd_so3

    from types import SimpleNamespace

    from geocbf_spec.reference import make_reference

    # a keep-out direction sweeping through the body z axis of a body that holds its attitude
    circle = SimpleNamespace(
        kind="circle", axis=[1, 0, 0], half_angle=np.pi / 2, phase=-0.3, rate=0.6
    )
    sweep = Pointing(
        [[0.0, 0.0, 1.0]], [[0.0, 1.0, 0.0]], [np.radians(20.0)], [-1.0],
        motion=(make_reference(circle),),
    )  # fmt: skip

    def hold(t, R, W):
        return -3.0 * vee(R - R.T) / 2.0 - 2.5 * so3.J @ W + np.cross(W, so3.J @ W)

    yield "moving-pointing", so3, sweep, np.eye(3), hold


@pytest.mark.parametrize("case", list(_closed_loop_cases()), ids=lambda c: c[0])
def test_cbf_filter_keeps_every_shape_safe_where_the_nominal_crosses(case):
    _, man, shape, q0, nominal = case
    xi0 = np.zeros(3)
    gamma = np.array([2.0])
    run = lambda filtered: _filtered_run(  # noqa: E731
        man, shape, q0, xi0, nominal, gamma, 5.0, 4.0, 5e-3, filtered
    )
    assert shape.values(man, 0.0, q0)[0] > 0
    free, safe = run(False), run(True)
    assert free < -1e-2  # the nominal controller leaves C
    assert safe >= -1e-9  # the filtered one stays in C


def test_speed_filter_keeps_the_rate_limit():
    man = make_manifold("SO3")
    shape = Speed([1.5])
    push = lambda t, R, W: np.array([3.0, -2.0, 1.0])  # noqa: E731  (spins up without bound)
    q0 = np.eye(3)
    run = lambda filtered: _filtered_run(  # noqa: E731
        man, shape, q0, np.zeros(3), push, np.zeros(1), 5.0, 2.0, 5e-3, filtered
    )
    assert run(False) < -1.0 and run(True) >= -1e-9
