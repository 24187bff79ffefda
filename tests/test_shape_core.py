"""The shape core (issues 12/13): ConstraintSet with blocks, the ball shape (fixed and moving
centres), rows generic over blocks with the time argument, and the compiled-step gating."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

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

import geocbf_spec as gc
from geocbf_spec.batch import simulate_many, step_batch
from geocbf_spec.errors import UsageError
from geocbf_spec.manifolds import dot, entry, matvec
from geocbf_spec.reference import ReferenceTrajectory, make_reference
from geocbf_spec.rows import ConstraintSet, ShapeBlock, cbf_rows, evaluate_rows
from geocbf_spec.shapes import Ball, Shape, shape_entry
from geocbf_spec.verify.context import distance_to_dcbf

ROOT = Path(__file__).resolve().parents[1]
ROW_KEYS = ("g", "h", "phi0", "phi1")


def _main_cbf_rows(man, centers, b, s, gamma, q, xi, a0, B):
    """rows.cbf_rows as it was on main before the shape core (the paper's balls)."""
    nd = len(man.point_shape)
    qb = q.reshape((*q.shape[: q.ndim - nd], 1, *q.shape[q.ndim - nd :]))
    xib = xi[..., None, :]
    e = man.error(qb, centers)
    edot = man.error_rate(qb, xib, centers, np.zeros(3))
    g = s * (b - man.psi(qb, centers))
    dg = -s[:, None] * e
    dgxi = dot(dg, xib)
    h = gamma * g + dgxi
    phi0 = np.matmul(dg, B)
    phi1 = gamma * dgxi - s * (dot(edot, xib) + dot(e, a0[..., None, :]))
    return g, h, phi0, phi1


def _split(cs: ConstraintSet, man, parts) -> ConstraintSet:
    """The same fixed balls as blocks over the index groups ``parts`` (any order)."""
    blocks = tuple(
        ShapeBlock(Ball(man, cs.centers[idx], cs.b[idx], cs.sign[idx]), np.array(idx))
        for idx in parts
    )
    return ConstraintSet(cs.names, sign=cs.sign, gamma=cs.gamma, mu=cs.mu, blocks=blocks)


def _rows(man, cs, q, xi, t=0.0):
    a0 = man.drift(q, xi)
    B = man.input_matrix(q)
    return cbf_rows(man, cs, q, xi, a0, B, t)


# ------------------------------------------------------------------------- ConstraintSet forms
@pytest.mark.parametrize("name", MANIFOLDS)
def test_fixed_ball_rows_are_mains_rows_bit_for_bit(name):
    rng = np.random.default_rng(3)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 5)
    q, xi = random_states(man, rng, 200)
    a0, B = man.drift(q, xi), man.input_matrix(q)
    new = cbf_rows(man, cs, q, xi, a0, B)
    old = _main_cbf_rows(man, cs.centers, cs.b, cs.sign, cs.gamma, q, xi, a0, B)
    for k, a, o in zip(ROW_KEYS, new, old, strict=True):
        np.testing.assert_allclose(a, o, rtol=1e-15, atol=1e-15, err_msg=k)
    # single state (no batch axes) too
    one = cbf_rows(man, cs, q[0], xi[0], a0[0], B[0])
    for k, a, o in zip(ROW_KEYS, one, old, strict=True):
        np.testing.assert_allclose(a, o[0], rtol=1e-15, atol=1e-15, err_msg=k)


@pytest.mark.parametrize("name", MANIFOLDS)
def test_legacy_constructor_equals_block_form(name):
    rng = np.random.default_rng(4)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 4)
    blk = ConstraintSet(
        cs.names,
        sign=cs.sign,
        gamma=cs.gamma,
        mu=cs.mu,
        blocks=(ShapeBlock(Ball(man, cs.centers, cs.b, cs.sign), np.arange(4)),),
    )
    pos = ConstraintSet(cs.names, cs.sign, cs.gamma, cs.mu, blocks=blk.blocks)  # positional
    np.testing.assert_array_equal(pos.mu, cs.mu)
    np.testing.assert_array_equal(pos.gamma, cs.gamma)
    assert pos.blocks == blk.blocks
    assert blk.in_order and cs.in_order and not cs.moving and blk.size == cs.size == 4
    np.testing.assert_array_equal(blk.centers, cs.centers)
    np.testing.assert_array_equal(blk.b, cs.b)
    q, xi = random_states(man, rng, 50)
    for k, a, o in zip(ROW_KEYS, _rows(man, blk, q, xi), _rows(man, cs, q, xi), strict=True):
        np.testing.assert_array_equal(a, o, err_msg=k)
    # frozen and read-only
    for arr in (cs.sign, cs.gamma, cs.mu, cs.centers, cs.b, cs.blocks[0].index):
        assert not arr.flags.writeable
    with pytest.raises(AttributeError):
        cs.mu = cs.mu  # type: ignore[misc]


@pytest.mark.parametrize("name", MANIFOLDS)
def test_permuted_blocks_scatter_to_the_users_order(name):
    rng = np.random.default_rng(5)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 6)
    mixed = _split(cs, man, ([4, 0, 2], [5], [3, 1]))
    assert not mixed.in_order and mixed.fixed_balls
    np.testing.assert_array_equal(mixed.centers, cs.centers)
    np.testing.assert_array_equal(mixed.b, cs.b)
    q, xi = random_states(man, rng, 40)
    for t in (0.0, 1.3):
        ref, got = _rows(man, cs, q, xi, t), _rows(man, mixed, q, xi, t)
        for k, a, o in zip(ROW_KEYS, got, ref, strict=True):
            np.testing.assert_array_equal(a, o, err_msg=k)
        # single state
        one = _rows(man, mixed, q[7], xi[7], t)
        for k, a, o in zip(ROW_KEYS, one, ref, strict=True):
            np.testing.assert_array_equal(a, o[7], err_msg=k)
    # a moving block among fixed ones: the moving constraints' rows land at their indices
    traj = random_reference(name, rng)
    mov = Ball(man, cs.centers[[1, 3]], cs.b[[1, 3]], cs.sign[[1, 3]], motion=(traj, None))
    fix = Ball(man, cs.centers[[0, 2, 4, 5]], cs.b[[0, 2, 4, 5]], cs.sign[[0, 2, 4, 5]])
    both = ConstraintSet(
        cs.names,
        sign=cs.sign,
        gamma=cs.gamma,
        mu=cs.mu,
        blocks=(ShapeBlock(fix, np.array([0, 2, 4, 5])), ShapeBlock(mov, np.array([1, 3]))),
    )
    assert both.moving and not both.fixed_balls
    t = 0.7
    g, h, p0, p1 = _rows(man, both, q, xi, t)
    a0, B = man.drift(q, xi), man.input_matrix(q)
    mg, _mh, mp0, _mp1 = mov.rows(man, t, q, xi, a0, B, cs.gamma[[1, 3]])
    np.testing.assert_array_equal(g[:, [1, 3]], mg)
    np.testing.assert_array_equal(p0[:, [1, 3]], mp0)
    ref = _rows(man, cs, q, xi)
    for k, a, o in zip(ROW_KEYS, (g, h, p0, p1), ref, strict=True):
        np.testing.assert_array_equal(a[:, [0, 2, 4, 5]], o[:, [0, 2, 4, 5]], err_msg=k)
        np.testing.assert_array_equal(a[:, 3], o[:, 3], err_msg=k)  # index 3 is fixed in mov


def test_constraint_set_refuses_bad_blocks_and_non_ball_centers():
    man = make_manifold("R3")
    ball = Ball(man, np.zeros((2, 3)), [1.0, 2.0], [1.0, -1.0])
    kw = {"sign": [1.0, -1.0], "gamma": [1.0, 1.0], "mu": [1.0, 1.0]}
    with pytest.raises(UsageError, match="permutation"):
        ConstraintSet(("a", "b"), blocks=(ShapeBlock(ball, np.array([0, 0])),), **kw)
    with pytest.raises(UsageError, match="signs"):
        ConstraintSet(("a", "b"), blocks=(ShapeBlock(ball, np.array([1, 0])),), **kw)
    with pytest.raises(UsageError, match="index: expected shape"):
        ShapeBlock(ball, np.array([0]))
    with pytest.raises(UsageError, match="not both"):
        ConstraintSet(("a", "b"), np.zeros((2, 3)), [1, 1], blocks=(), **kw)
    with pytest.raises(UsageError, match="missing centers, b"):
        ConstraintSet(("a", "b"), **kw)
    with pytest.raises(UsageError, match=r"sign: expected shape \(2,\)"):
        ConstraintSet(("a", "b"), np.zeros((2, 3)), [1, 1], [1.0], [1, 1], [1, 1])
    moving = Ball(man, np.zeros((2, 3)), [1.0, 2.0], [1.0, -1.0], motion=(_line(), None))
    cs = ConstraintSet(("a", "b"), blocks=(ShapeBlock(moving, np.arange(2)),), **kw)
    for attr in ("centers", "b"):
        with pytest.raises(UsageError, match=r"fixed balls.*ball \(moving\).*cs\.blocks"):
            getattr(cs, attr)


def _line(v=(0.5, -0.3, 0.2), p0=(1.0, 0.0, 0.0)):
    sig = [SimpleNamespace(offset=o, rate=r, terms=()) for o, r in zip(p0, v, strict=True)]
    return make_reference(SimpleNamespace(kind="sines", x=sig[0], y=sig[1], z=sig[2]))


# ------------------------------------------------------------------------- moving ball rows
def _moving_set(name, rng, l=3):
    man = make_manifold(name)
    fixed = random_constraints(man, rng, l)
    motion = tuple(random_reference(name, rng) for _ in range(l))
    ball = Ball(man, fixed.centers, fixed.b, fixed.sign, motion=motion)
    cs = ConstraintSet(
        fixed.names,
        sign=fixed.sign,
        gamma=fixed.gamma,
        mu=fixed.mu,
        blocks=(ShapeBlock(ball, np.arange(l)),),
    )
    return man, cs


@pytest.mark.parametrize("name", MANIFOLDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_moving_ball_rows_match_finite_differences(name, seed):
    """d g/dt = gdot and d h/dt = phi0.u + phi1 along (q(t), xi(t), p(t)), the centres moving."""
    rng = np.random.default_rng(100 + seed)
    man, cs = _moving_set(name, rng)
    clf = random_clf(rng)
    ref = random_reference(name, rng)
    n = 300
    q0, xi0 = random_states(man, rng, n)
    u = rng.uniform(-20, 20, (n, 3))
    t0, dt = rng.uniform(0.0, 5.0, n), 1e-5

    def accel(t, q, xi):
        return man.drift(q, xi) + matvec(man.input_matrix(q), u)

    qp, xp = rk4_flow(man, q0, xi0, accel, 0.0, dt, 2)
    qm, xm = rk4_flow(man, q0, xi0, accel, 0.0, -dt, 2)
    Rp = evaluate_rows(man, cs, clf, qp, xp, ref(t0 + dt), t0 + dt)
    Rm = evaluate_rows(man, cs, clf, qm, xm, ref(t0 - dt), t0 - dt)
    R0 = evaluate_rows(man, cs, clf, q0, xi0, ref(t0), t0)
    gdot = R0.h - cs.gamma * R0.g
    dg = (Rp.g - Rm.g) / (2 * dt)
    dh = (Rp.h - Rm.h) / (2 * dt)
    pred_h = np.einsum("nlk,nk->nl", R0.phi0, u) + R0.phi1
    assert np.max(np.abs(dg - gdot) / (1 + np.abs(gdot))) < 1e-6
    assert np.max(np.abs(dh - pred_h) / (1 + np.abs(pred_h))) < 1e-6
    # the centres really move: the fixed-centre rows differ
    fixed = ConstraintSet(
        cs.names, cs.blocks[0].shape.positions(0.0), cs.blocks[0].shape.b, cs.sign, cs.gamma,
        cs.mu,
    )  # fmt: skip
    Rf = evaluate_rows(man, fixed, clf, q0, xi0, ref(t0), t0)
    assert np.max(np.abs(Rf.h - R0.h)) > 1e-3


@pytest.mark.parametrize("name", MANIFOLDS)
def test_moving_ball_with_a_constant_centre_is_the_fixed_ball(name):
    rng = np.random.default_rng(7)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 3)
    const = tuple(
        make_reference(
            SimpleNamespace(kind="constant", point=c, attitude=c)
            if man.point_shape == (3,)
            else SimpleNamespace(kind="constant", point=None, attitude=c)
        )
        for c in cs.centers
    )
    moving = Ball(man, cs.centers, cs.b, cs.sign, motion=const)
    assert moving.moving
    mcs = ConstraintSet(
        cs.names, sign=cs.sign, gamma=cs.gamma, mu=cs.mu, blocks=(ShapeBlock(moving, np.arange(3)),)
    )
    q, xi = random_states(man, rng, 200)
    for t in (0.0, 2.5, rng.uniform(0, 9, 200)):
        got, ref = _rows(man, mcs, q, xi, t), _rows(man, cs, q, xi, t)
        for k, a, o in zip(ROW_KEYS, got, ref, strict=True):
            np.testing.assert_allclose(a, o, rtol=1e-12, atol=1e-12, err_msg=k)
        np.testing.assert_allclose(moving.values(man, t, q), got[0], rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------- the Ball protocol
@pytest.mark.parametrize("name", MANIFOLDS)
def test_ball_geometry_methods(name):
    rng = np.random.default_rng(8)
    man = make_manifold(name)
    cs = random_constraints(man, rng, 3)
    ball = cs.blocks[0].shape.with_manifold(man)
    motion = (random_reference(name, rng), None, None)
    mball = Ball(man, cs.centers, cs.b, cs.sign, motion=motion)
    U = rng.random((64, man.cube_dim))
    for shape, t in ((ball, 0.0), (mball, 1.7)):
        for i in range(3):
            pts = shape.boundary_points(man, t, i, U)
            assert pts.shape == (64, *man.point_shape)
            np.testing.assert_allclose(shape.values(man, t, pts)[:, i], 0.0, atol=1e-9)
        q, _ = random_states(man, rng, 30)
        d = shape.singular_distance(man, t, q)
        assert d.shape == (30, 3)
        P = shape.positions(t)
        np.testing.assert_allclose(d.min(-1), distance_to_dcbf(man, q, P), rtol=1e-14)
    # the components of D: error(q, p) = 0 there, in C exactly when g >= 0
    comps = ball.singular_components(man)
    labels = [c.label for c in comps]
    assert sorted(set(labels)) == sorted(entry(man).singular_labels)
    assert len(comps) == 3 * len(entry(man).singular_components)
    for c in comps:
        pts = c.sample(rng.random((5, c.cube_dim)), 0.0)
        assert pts.shape == (5, *man.point_shape)
        e = man.error(pts, ball.centers[c.index])
        np.testing.assert_allclose(e, 0.0, atol=1e-9)
        assert c.in_c == bool(ball.values(man, 0.0, pts[:1])[0, c.index] >= 0)
    # the moving centre's components depend on t; the fixed ones of the same block do not
    for c in mball.singular_components(man):
        assert (c.in_c is None) == (c.index == 0)
    # pictures and describe
    pics = ball.picture(man, 0.0, ("a", "b", "c"))
    assert [p.label for p in pics] == ["a", "b", "c"]
    kind = {"R3": "surface", "S2": "curve", "SO3": "attitude"}[name]
    assert {p.kind for p in pics} == {kind}
    if kind != "attitude":
        pts = np.stack([pics[0].data[k].ravel() for k in "XYZ"], axis=-1)
        np.testing.assert_allclose(ball.values(man, 0.0, pts)[:, 0], 0.0, atol=1e-9)
    text = ball.describe(0)
    assert text.startswith(f"ball keep {'inside' if cs.sign[0] > 0 else 'outside'} centre")
    assert ("radius" if name == "R3" else "half-angle") in text
    assert "moving (" in mball.describe(0) and "moving" not in mball.describe(1)


def test_ball_refuses_bad_parameters():
    man = make_manifold("S2")
    with pytest.raises(UsageError, match=r"centers: expected shape \(1, 3\) on S2"):
        Ball(man, np.zeros((1, 3, 3)), [1.0], [1.0])
    with pytest.raises(UsageError, match="sign"):
        Ball(man, np.zeros((1, 3)), [1.0], [0.5])
    with pytest.raises(UsageError, match="motion: expected 1 entries"):
        Ball(man, np.zeros((1, 3)), [1.0], [1.0], motion=(None, None))
    with pytest.raises(UsageError, match="finite"):
        Ball(man, np.full((1, 3), np.nan), [1.0], [1.0])
    with pytest.raises(UsageError, match="centers: expected an array"):
        Ball(man, None, [1.0], [1.0])
    # a moving centre must move on the ball's manifold (an R3 family on S2 is refused)
    r3_family = _line()
    s2_family = random_reference("S2", np.random.default_rng(0))
    with pytest.raises(UsageError, match=r"motion\[0\]: expected a trajectory on SO3"):
        Ball(make_manifold("SO3"), np.eye(3)[None], [1.0], [1.0], motion=(s2_family,))
    assert Ball(man, np.array([[0.0, 0.0, 1.0]]), [1.0], [1.0], motion=(s2_family,)).moving
    assert Ball(make_manifold("R3"), np.zeros((1, 3)), [1.0], [1.0], motion=(r3_family,)).moving
    with pytest.raises(UsageError, match=r"ConstraintSet: centers: expected 2 centres"):
        ConstraintSet(("a", "b"), np.zeros((3, 3)), [1, 1], [1, 1], [1, 1], [1, 1])
    b = Ball(man, np.array([[0.0, 0.0, 1.0]]), [1.0], [1.0])
    with pytest.raises(UsageError, match="immutable"):
        b.b = np.ones(1)
    with pytest.raises(ValueError, match="read-only"):
        b.centers[0, 0] = 1.0


def test_ball_entry_builds_fixed_and_moving_centres():
    man = make_manifold("R3")
    fam = SimpleNamespace(
        kind="sines",
        x=SimpleNamespace(offset=4.0, rate=-0.5, terms=()),
        y=0.2,
        z=0.0,
    )
    models = [
        SimpleNamespace(name="post", shape="ball", center=[1, 0, 0], keep="outside", b=0.045),
        SimpleNamespace(name="intruder", shape="ball", center=fam, keep="outside", b=0.125),
    ]
    ball = shape_entry("ball").build(man, models, make_reference)
    assert isinstance(ball, Ball) and ball.moving and ball.size == 2
    np.testing.assert_array_equal(ball.sign, [-1.0, -1.0])
    np.testing.assert_allclose(ball.positions(2.0), [[1, 0, 0], [3.0, 0.2, 0.0]])
    assert shape_entry("ball").manifolds is None


# ------------------------------------------------------------------------- controller paths
@pytest.fixture(scope="module")
def r3_ctrl():
    return gc.compile_spec(gc.load_spec(ROOT / "specs" / "paper_fig2_point_mass.yaml"))


def test_moving_set_runs_on_the_numpy_path_and_says_why(r3_ctrl):
    ctrl = r3_ctrl
    assert ctrl._fast is not None and ctrl.fast_reason is None
    cs = ctrl.constraints
    ball = cs.blocks[0].shape
    # a user-made trajectory (no family): the kernel cannot evaluate it (a built-in family
    # is compiled: tests/test_fast_shapes.py)
    line = _line()
    motion = (ReferenceTrajectory("user", line.fn, True),) + (None,) * (cs.size - 1)
    mcs = ConstraintSet(
        cs.names,
        sign=cs.sign,
        gamma=cs.gamma,
        mu=cs.mu,
        blocks=(
            ShapeBlock(Ball(None, ball.centers, ball.b, ball.sign, motion), np.arange(cs.size)),
        ),
    )
    mc = ctrl.replace(constraints=mcs)
    assert mc._fast is None
    assert "moving" in mc.fast_reason and "numpy path" in mc.fast_reason
    assert ctrl.replace(compiled=False).fast_reason == "compiled=False"
    # the moving centre is read at the step's own t (Controller.step/evaluate, step_batch)
    rng = np.random.default_rng(9)
    q, v = random_states(ctrl.manifold, rng, 6)
    ts = np.linspace(0.0, 3.0, 6)
    for i in range(6):
        r = mc.step(float(ts[i]), q[i], v[i])
        g = mcs.blocks[0].shape.values(ctrl.manifold, ts[i], q[i])
        np.testing.assert_array_equal(r.rows.g, g)
        np.testing.assert_array_equal(mc.evaluate(float(ts[i]), q[i], v[i]).g, g)
    bs = step_batch(mc, ts, q, v)
    for i in range(6):
        np.testing.assert_allclose(bs.u[i], mc.step(float(ts[i]), q[i], v[i]).u, rtol=1e-7)
    # a fixed-ball set given as blocks (any order) keeps the compiled step
    perm = _split(cs, ctrl.manifold, (list(range(cs.size))[::-1],))
    pc = ctrl.replace(constraints=perm)
    assert pc._fast is not None and pc.fast_reason is None
    for i in range(6):
        np.testing.assert_allclose(
            pc.step(float(ts[i]), q[i], v[i]).u, ctrl.step(float(ts[i]), q[i], v[i]).u, rtol=1e-9
        )


def test_controller_refuses_balls_of_another_manifold(r3_ctrl):
    so3 = Ball(None, np.tile(np.eye(3), (1, 1, 1)), [0.5], [1.0])
    cs = ConstraintSet(("x",), sign=[1.0], gamma=[1.0], mu=[1.0], blocks=(ShapeBlock(so3, [0]),))
    with pytest.raises(UsageError, match=r"Controller: constraints: Ball: centers"):
        r3_ctrl.replace(constraints=cs)


def test_evaluate_rows_without_constraints_has_the_input_width():
    man = make_manifold("SO3")
    cs = ConstraintSet((), np.zeros((0, 3, 3)), [], [], [], [])
    q, xi = random_states(man, np.random.default_rng(1), 4)
    ref = random_reference("SO3", np.random.default_rng(2))
    R = evaluate_rows(man, cs, random_clf(np.random.default_rng(3)), q, xi, ref(np.zeros(4)))
    assert R.phi0.shape == (4, 0, man.input_matrix(q).shape[-1]) and R.g.shape == (4, 0)
    assert gc.ConstraintSet is ConstraintSet


def test_simulate_and_simulate_many_read_moving_centres_at_each_step(r3_ctrl):
    """The recorded g of a closed loop is the moving ball's g at each step's own t."""
    ctrl = r3_ctrl
    cs = ctrl.constraints
    ball = cs.blocks[0].shape
    # the inner (keep-outside) sphere drifts along +x: g changes with t at a fixed state
    motion = tuple(_line(v=(0.4, 0.0, 0.0), p0=(0.0, 0.0, 0.0)) if s < 0 else None
                   for s in ball.sign)  # fmt: skip
    mcs = ConstraintSet(
        cs.names,
        sign=cs.sign,
        gamma=cs.gamma,
        mu=cs.mu,
        blocks=(
            ShapeBlock(Ball(None, ball.centers, ball.b, ball.sign, motion), np.arange(cs.size)),
        ),
    )
    mc = ctrl.replace(constraints=mcs)
    res = gc.simulate(mc, t_final=0.2, dt=0.01)
    shape = mc.constraints.blocks[0].shape
    for k in range(len(res.t)):
        np.testing.assert_allclose(
            res.g[k], shape.values(mc.manifold, res.t[k], res.q[k]), rtol=1e-12, atol=1e-12
        )
    fixed = gc.simulate(ctrl, t_final=0.2, dt=0.01)
    assert np.max(np.abs(fixed.g - res.g)) > 1e-3  # the motion changed the run
    many = simulate_many(mc, t_final=0.2, dt=0.01, Q0=res.q[:1], V0=res.v[:1])
    np.testing.assert_allclose(many.min_g[0], res.g.min(axis=0), rtol=1e-9, atol=1e-9)


class _Disguised(Shape):
    """A shape the compiled step does not know: the fixed balls under another name."""

    name = "disguised_ball"

    def __init__(self, ball):
        self.ball = ball
        self.sign = ball.sign

    @property
    def size(self):
        return self.ball.size

    def values(self, man, t, q):
        return self.ball.values(man, t, q)

    def rows(self, man, t, q, xi, a0, B, gamma):
        return self.ball.rows(man, t, q, xi, a0, B, gamma)

    def singular_components(self, man):
        return self.ball.singular_components(man)

    def singular_distance(self, man, t, q):
        return self.ball.singular_distance(man, t, q)

    def boundary_points(self, man, t, index, U):
        return self.ball.boundary_points(man, t, index, U)

    def picture(self, man, t, names):
        return self.ball.picture(man, t, names)


@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter", "clf_min_norm"])
def test_other_shapes_take_the_generic_numpy_path(r3_ctrl, kind):
    ctrl = r3_ctrl.with_kind(kind)
    cs = ctrl.constraints
    ball = cs.blocks[0].shape
    # constraint 1 as a foreign shape, constraint 0 a ball: mixed blocks in permuted order
    b0 = Ball(None, ball.centers[:1], ball.b[:1], ball.sign[:1])
    b1 = _Disguised(Ball(None, ball.centers[1:], ball.b[1:], ball.sign[1:]))
    mixed = ConstraintSet(
        cs.names, cs.sign, cs.gamma, cs.mu, blocks=(ShapeBlock(b1, [1]), ShapeBlock(b0, [0]))
    )
    mc = ctrl.replace(constraints=mixed)
    assert mc._fast is None and "disguised_ball constraints" in mc.fast_reason
    assert ctrl._fast is not None
    with pytest.raises(UsageError, match=r"fixed balls.*disguised_ball"):
        mixed.centers  # noqa: B018
    rng = np.random.default_rng(11)
    q, v = random_states(ctrl.manifold, rng, 20)
    for i in range(20):
        a, b = mc.step(0.1 * i, q[i], v[i]), ctrl.step(0.1 * i, q[i], v[i])
        assert a.status == b.status
        np.testing.assert_allclose(a.u, b.u, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(a.rows.h, b.rows.h, rtol=1e-12, atol=1e-12)


def test_check_prints_each_constraints_shape(capsys):
    from geocbf_spec import cli

    assert cli.main(["check", str(ROOT / "specs" / "paper_fig2_point_mass.yaml")]) == 0
    out = capsys.readouterr().out
    assert "inner_sphere" in out and "ball keep outside centre [0, 0, 0] b 0.5 (radius 1)" in out
    assert "ball keep inside centre [0, 0, 0] b 4.5 (radius 3)" in out
