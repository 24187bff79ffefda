"""The compiled step (geocbf_spec.fast) on every constraint shape, against the numpy path.

Issue 13: "the compiled step equals the oracle for every shape". Each shape writes its kernel row
through ``Shape.kernel_params``; the kernel evaluates the general form of MATH.md section 8 once.
The numpy path (``shapes/*.py`` + ``rows.py``, ``compiled=False``) is the oracle: on hundreds of
random states and times, every controller kind, with and without bounds, both fallbacks, the
compiled step gives the same ``u`` (1e-10 relative), rows, statuses and active sets exactly --
for each shape alone on each of its manifolds, and for mixed sets of 10 shapes in permuted order.
"""

from __future__ import annotations

import zlib
from types import SimpleNamespace

import numpy as np
import pytest
from cases import make_manifold, random_clf, random_reference, random_states

import geocbf_spec as gc
import geocbf_spec.fast as fast_mod
from geocbf_spec.fast import kernels as K
from geocbf_spec.lie import exp_so3
from geocbf_spec.reference import ReferenceTrajectory, make_reference
from geocbf_spec.rows import ConstraintSet, ShapeBlock
from geocbf_spec.shapes import Ball, Shape
from geocbf_spec.shapes.euclid import Cylinder, Ellipsoid, HalfSpace
from geocbf_spec.shapes.pointing import Pointing, align
from geocbf_spec.shapes.speed import Speed

RTOL = 1e-10
ROW_FIELDS = ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v", "psi")
QP_KINDS = ("clf_qp", "clf_cbf_qp", "safety_filter")
TIGHT = (np.full(3, -1.5), np.full(3, 1.5))


def _seed(*parts):
    return zlib.crc32(repr(parts).encode())  # stable across runs (hash() is salted)


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = 1.0 + np.abs(b).max(initial=0.0)
    assert np.abs(a - b).max(initial=0.0) <= rtol * scale, (a, b)


def _same_step(a, b):
    _close(a.u, b.u)
    _close(a.v, b.v)
    _close(a.delta, b.delta)
    assert a.status == b.status
    assert a.feasible == b.feasible
    assert np.array_equal(a.active, b.active)
    for f in ROW_FIELDS:
        _close(getattr(a.rows, f), getattr(b.rows, f))


# ------------------------------------------------------------------------------ shape factories
def _unit(rng, k):
    return rng.standard_normal((k, 3))


def _halfspace(man, rng, k):
    return HalfSpace(3.0 * _unit(rng, k), rng.uniform(-1.0, 4.0, k))


def _ellipsoid(man, rng, k):
    return Ellipsoid(
        rng.uniform(-1.0, 1.0, (k, 3)),
        rng.uniform(0.3, 2.0, (k, 3)),
        exp_so3(rng.uniform(-2.0, 2.0, (k, 3))),
        rng.choice([-1.0, 1.0], k),
    )


def _cylinder(man, rng, k):
    return Cylinder(
        rng.uniform(-1.0, 1.0, (k, 3)), _unit(rng, k), rng.uniform(0.2, 2.0, k),
        rng.choice([-1.0, 1.0], k),
    )  # fmt: skip


def _speed(man, rng, k):
    return Speed(rng.uniform(1.0, 5.0, k))


def _ball(man, rng, k, moving=False):
    box = (np.full(3, -1.0), np.full(3, 1.0))
    c = man.random_point(rng, k, box=box)
    motion = None
    if moving:  # one centre fixed inside a moving block (the block's moving form)
        motion = tuple(random_reference(man.name, rng) if i else None for i in range(k))
        motion = motion if k > 1 else (random_reference(man.name, rng),)
    return Ball(man, c, rng.uniform(0.1, 1.5, k), rng.choice([-1.0, 1.0], k), motion=motion)


def _moving_ball(man, rng, k):
    return _ball(man, rng, k, moving=True)


def _pointing(man, rng, k, moving=False):
    motion = None
    if moving:  # a circle (spherical family) and a fixed direction in one block
        motion = tuple(random_reference("S2", rng) if i % 2 == 0 else None for i in range(k))
    return Pointing(
        _unit(rng, k), _unit(rng, k), rng.uniform(0.3, 2.5, k), rng.choice([-1.0, 1.0], k),
        motion=motion,
    )  # fmt: skip


def _moving_pointing(man, rng, k):
    return _pointing(man, rng, k, moving=True)


FACTORIES = {
    "halfspace": _halfspace,
    "ellipsoid": _ellipsoid,
    "cylinder": _cylinder,
    "speed": _speed,
    "ball": _ball,
    "ball_moving": _moving_ball,
    "pointing": _pointing,
    "pointing_moving": _moving_pointing,
}
ON = {
    "R3": ("halfspace", "ellipsoid", "cylinder", "speed", "ball", "ball_moving"),
    "S2": ("speed", "ball", "ball_moving"),
    "SO3": ("pointing", "pointing_moving", "speed", "ball", "ball_moving"),
}
CASES = [(m, s) for m in ON for s in ON[m]]


def _set(man, shapes, rng, shuffle=True):
    """A constraint set of the given blocks, their constraints interleaved in the user's order."""
    l = sum(s.size for s in shapes)
    perm = rng.permutation(l) if shuffle else np.arange(l)
    blocks, sign, gamma, o = [], np.zeros(l), rng.uniform(0.5, 4.0, l), 0
    for s in shapes:
        idx = perm[o : o + s.size]
        o += s.size
        blocks.append(ShapeBlock(s, idx))
        sign[idx] = s.sign
        if s.relative_degree == 1:
            gamma[idx] = 0.0
    names = tuple(f"c{i}" for i in range(l))
    return ConstraintSet(names, sign=sign, gamma=gamma, mu=rng.uniform(0.5, 10.0, l),
                         blocks=tuple(blocks))  # fmt: skip


def _pair(man, cs, rng, **kw):
    clf, ref = random_clf(rng), random_reference(man.name, rng)
    fast = gc.Controller(man, cs, clf, ref, **kw)
    slow = gc.Controller(man, cs, clf, ref, compiled=False, **kw)
    assert fast._fast is not None and fast.fast_reason is None, fast.fast_reason
    assert slow._fast is None
    return fast, slow


def _compare(fast, slow, rng, n, t_max=4.0):
    """``n`` random states and times through both paths; how many the compiled path served."""
    man = fast.manifold
    q, v = random_states(man, rng, n)
    v[::2] *= 0.1  # slow states too: mostly feasible QPs next to the infeasible fast ones
    served, statuses, active = 0, set(), 0
    for i in range(n):
        t = float(rng.uniform(0.1, t_max))  # moving shapes at t != 0
        a, b = fast.step(t, q[i], v[i]), slow.step(t, q[i], v[i])
        _same_step(a, b)
        served += fast._fast.run(t, q[i], v[i], True, 0.0) is not None
        statuses.add(a.status)
        active += int(a.active.sum())
        # RK4 stage points: unchecked, off the manifold
        qs = q[i] + 1e-4 * np.ones_like(q[i])
        _same_step(fast.step(t, qs, v[i], check=False), slow.step(t, qs, v[i], check=False))
    return served, statuses, active


# ------------------------------------------------------------------------------ one shape
@pytest.mark.parametrize(("mname", "shape"), CASES, ids=[f"{m}-{s}" for m, s in CASES])
@pytest.mark.parametrize("kind", QP_KINDS)
def test_each_shape_compiled_equals_numpy(mname, shape, kind):
    rng = np.random.default_rng(_seed(mname, shape, kind))
    man = make_manifold(mname)
    # two blocks of the shape (3 + 2 constraints), interleaved
    cs = _set(man, [FACTORIES[shape](man, rng, 3), FACTORIES[shape](man, rng, 2)], rng)
    served = total = 0
    statuses: set[str] = set()
    actives = 0
    for bounds in (None, TIGHT):
        for fallback in ("zero", "least_violation"):
            fast, slow = _pair(man, cs, rng, kind=kind, bounds=bounds, fallback=fallback)
            s, st, act = _compare(fast, slow, rng, 60)
            served, total, statuses, actives = served + s, total + 60, statuses | st, actives + act
    assert served >= 0.6 * total, (served, total)  # the compiled path is really taken
    if kind != "clf_qp":
        assert actives > 0, "some CBF row must be active"
        assert "optimal" in statuses


@pytest.mark.parametrize(("mname", "shape"), CASES, ids=[f"{m}-{s}" for m, s in CASES])
@pytest.mark.parametrize("kind", ["geometric_pd", "clf_min_norm"])
def test_each_shape_closed_form_kinds_compile(mname, shape, kind):
    rng = np.random.default_rng(_seed(mname, shape, kind))
    man = make_manifold(mname)
    cs = _set(man, [FACTORIES[shape](man, rng, 3)], rng)
    for bounds in (None, TIGHT):
        fast, slow = _pair(man, cs, rng, kind=kind, bounds=bounds)
        served, _, _ = _compare(fast, slow, rng, 30)
        assert served >= 25


# ------------------------------------------------------------------------------ mixed sets
def _levels(man, rng, sign):
    """Ball levels: large balls to keep inside, small ones to keep outside (a nonempty C)."""
    big, small = {"R3": (3.0, 5.0), "S2": (1.2, 1.7), "SO3": (1.4, 1.9)}[man.name], (0.05, 0.2)
    return np.where(sign > 0, rng.uniform(*big, sign.size), rng.uniform(*small, sign.size))


def _safe_ball(man, rng, k, moving=False):
    sign = np.where(np.arange(k) % 2 == 0, -1.0, 1.0)
    box = (np.full(3, -0.3), np.full(3, 0.3))
    motion = None
    if moving:
        motion = tuple(random_reference(man.name, rng) if s < 0 else None for s in sign)
    return Ball(man, man.random_point(rng, k, box=box), _levels(man, rng, sign), sign,
                motion=motion)  # fmt: skip


def _mixed(mname, rng):
    """10 constraints of every shape the manifold has, several blocks, permuted order; the
    shapes leave a nonempty safe set around the origin (feasible and infeasible QPs both)."""
    man = make_manifold(mname)
    if mname == "R3":
        N = _unit(rng, 3)
        shapes = [
            HalfSpace(N[:2], rng.uniform(1.5, 3.0, 2) * np.linalg.norm(N[:2], axis=1)),
            Cylinder(rng.uniform(-0.2, 0.2, (1, 3)), _unit(rng, 1), [2.8], [1.0]),
            Ellipsoid([[0.1, -0.1, 0.2], [1.5, 0.5, -0.5]], [[2.5, 3.0, 2.8], [0.3, 0.5, 0.4]],
                      exp_so3(rng.uniform(-2.0, 2.0, (2, 3))), [1.0, -1.0]),
            _speed(man, rng, 1),
            _safe_ball(man, rng, 2, moving=True),
            Cylinder([[0.5, 1.5, 0.0]], _unit(rng, 1), [0.3], [-1.0]),
            HalfSpace(N[2:], [2.5 * np.linalg.norm(N[2])]),
        ]  # fmt: skip
    elif mname == "SO3":
        shapes = [
            Pointing(_unit(rng, 2), _unit(rng, 2), [2.6, 0.4], [1.0, -1.0]),
            _speed(man, rng, 1),
            Pointing(_unit(rng, 3), _unit(rng, 3), [0.5, 2.5, 0.3], [-1.0, 1.0, -1.0],
                     motion=(random_reference("S2", rng), None, random_reference("S2", rng))),
            _safe_ball(man, rng, 2),
            _safe_ball(man, rng, 2, moving=True),
        ]  # fmt: skip
    else:
        shapes = [_safe_ball(man, rng, 3), _speed(man, rng, 2), _safe_ball(man, rng, 3, True),
                  _safe_ball(man, rng, 2)]  # fmt: skip
    cs = _set(man, shapes, rng)
    assert cs.size == 10 and len(cs.blocks) >= 4
    return man, cs


@pytest.mark.parametrize("mname", ["R3", "S2", "SO3"])
@pytest.mark.parametrize("kind", QP_KINDS)
@pytest.mark.parametrize("c_path", [True, False], ids=["C", "daqp.solve"])
def test_mixed_sets_of_ten_shapes(mname, kind, c_path, monkeypatch):
    monkeypatch.setattr(fast_mod, "C_PATH", [c_path])
    rng = np.random.default_rng(_seed(mname, kind, c_path))
    man, cs = _mixed(mname, rng)
    statuses: set[str] = set()
    served = 0
    for bounds in (None, TIGHT):
        for fallback in ("zero", "least_violation"):
            fast, slow = _pair(man, cs, rng, kind=kind, bounds=bounds, fallback=fallback)
            assert fast._fast.c_path == c_path
            s, st, _ = _compare(fast, slow, rng, 50)
            served, statuses = served + s, statuses | st
            # step_into writes the same result into a preallocated output
            out = fast.step_output()
            q, v = random_states(man, rng, 5)
            for i in range(5):
                fast.step_into(out, 1.3, q[i], v[i])
                r = slow.step(1.3, q[i], v[i])
                _close(out.u, r.u)
                assert out.status == r.status and np.array_equal(out.active, r.active)
    assert served >= 0.6 * 200
    if kind != "clf_qp":
        assert statuses >= {"optimal", "infeasible_fallback"}, statuses


def test_mixed_closed_loop_agrees():
    """A closed loop through a drone-like R3 set with a moving ball: the same run both ways."""
    rng = np.random.default_rng(3)
    man = make_manifold("R3")
    cs = _set(man, [_halfspace(man, rng, 3), _cylinder(man, rng, 2), _moving_ball(man, rng, 2),
                    _speed(man, rng, 1)], rng)  # fmt: skip
    fast, slow = _pair(man, cs, rng, bounds=(np.full(3, -30.0), np.full(3, 30.0)))
    q0, v0 = np.zeros(3), np.zeros(3) + 0.1
    ra = gc.simulate(fast, t_final=0.5, dt=1e-3, q0=q0, v0=v0)
    rb = gc.simulate(slow, t_final=0.5, dt=1e-3, q0=q0, v0=v0)
    _close(ra.q, rb.q, 1e-9)
    _close(ra.u, rb.u, 1e-9)
    assert list(ra.status) == list(rb.status)


# ------------------------------------------------------------------------------ singular states
def test_degenerate_rows_agree():
    """At points of D (speed at rest, a cylinder's axis, an ellipsoid's centre, an aligned
    pointing axis) the kernel declines and both paths give the reference path's answer."""
    rng = np.random.default_rng(5)
    man = make_manifold("R3")
    cyl, ell, sp = _cylinder(man, rng, 1), _ellipsoid(man, rng, 1), _speed(man, rng, 1)
    cs = _set(man, [cyl, ell, sp, _halfspace(man, rng, 1)], rng)
    fast, slow = _pair(man, cs, rng)
    v = np.array([0.3, -0.2, 0.1])
    on_axis = cyl.point[0] + 0.8 * cyl.axis[0]
    for t, q, vv in ((0.4, np.array([0.5, 0.2, -0.3]), np.zeros(3)), (0.7, on_axis, v),
                     (1.1, ell.center[0], v)):  # fmt: skip
        assert fast._fast.run(t, q, vv, True, 0.0) is None  # declined: phi0 = 0
        _same_step(fast.step(t, q, vv), slow.step(t, q, vv))
    so3 = make_manifold("SO3")
    po = _pointing(so3, rng, 1)
    cs = _set(so3, [po, _speed(so3, rng, 1)], rng)
    fast, slow = _pair(so3, cs, rng)
    R = align(po.body_axis[0], po.direction[0])  # R b = r: phi0 = 0
    w = np.array([0.2, 0.1, -0.3])
    assert fast._fast.run(0.2, R, w, True, 0.0) is None
    _same_step(fast.step(0.2, R, w), slow.step(0.2, R, w))


# ------------------------------------------------------------------------------ kernel_params
def test_kernel_params_layouts():
    """Each shape class writes its own code and row; fast/ only stacks them."""
    rng = np.random.default_rng(1)
    r3, so3 = make_manifold("R3"), make_manifold("SO3")
    for shape, code, width in (
        (_halfspace(r3, rng, 2), K.SH_HALFSPACE, 4),
        (_ellipsoid(r3, rng, 2), K.SH_ELLIPSOID, 13),
        (_cylinder(r3, rng, 2), K.SH_CYLINDER, 14),
        (_speed(r3, rng, 2), K.SH_SPEED, 1),
        (_ball(r3, rng, 2), K.SH_BALL, 11),
        (_ball(so3, rng, 2), K.SH_BALL, 11),
        (_pointing(so3, rng, 2), K.SH_POINTING, K.POINTING_REF + 1),
    ):
        codes, rows = shape.kernel_params()
        assert codes.tolist() == [code] * shape.size and rows.shape == (shape.size, width)
    codes, rows = _moving_ball(r3, rng, 2).kernel_params()
    assert codes.tolist() == [K.SH_BALL_MOVING] * 2
    assert rows[0, K.BALL_REF] == K.REF_CONSTANT and rows[1, K.BALL_REF] == K.REF_SINES
    codes, rows = _moving_pointing(so3, rng, 2).kernel_params()
    assert rows[0, K.POINTING_REF] == K.REF_SPHERICAL and rows[1, K.POINTING_REF] == K.REF_NONE


def _user_made(traj):
    return ReferenceTrajectory("user", traj.fn, True)  # no family: the kernel cannot sample it


class _MyCylinder(Cylinder):
    def hessian(self, t, q, qd):  # a subclass may change the mathematics
        return 2.0 * super().hessian(t, q, qd)


def test_what_the_kernel_cannot_compute_runs_on_the_numpy_path_and_says_why():
    rng = np.random.default_rng(2)
    r3, so3 = make_manifold("R3"), make_manifold("SO3")
    base = _ball(r3, rng, 2)
    user = Ball(r3, base.centers, base.b, base.sign,
                motion=(_user_made(random_reference("R3", rng)), None))  # fmt: skip
    po = _pointing(so3, rng, 1)
    upo = Pointing(po.body_axis, po.direction, po.half_angle, po.sign,
                   motion=(_user_made(random_reference("S2", rng)),))  # fmt: skip
    cyl = _cylinder(r3, rng, 1)
    sub = _MyCylinder(cyl.point, cyl.axis, cyl.radius, cyl.sign)
    assert Shape.kernel_params(sub) is None  # the protocol's default
    for man, shapes, word in (
        (r3, [user, _halfspace(r3, rng, 1)], "ball (moving)"),
        (so3, [upo, _speed(so3, rng, 1)], "pointing (moving)"),
        (r3, [sub, _speed(r3, rng, 1)], "cylinder"),
    ):
        cs = _set(man, shapes, rng)
        ctrl = gc.Controller(man, cs, random_clf(rng), random_reference(man.name, rng))
        assert ctrl._fast is None
        assert word in ctrl.fast_reason and "numpy path" in ctrl.fast_reason, ctrl.fast_reason
        q, v = random_states(man, rng, 3)
        ctrl.step(0.3, q[0], v[0])  # the numpy path serves it
    # the subclass's own rows are what the controller uses
    cs = _set(r3, [sub], rng, shuffle=False)
    ctrl = gc.Controller(r3, cs, random_clf(rng), random_reference("R3", rng))
    q, v = random_states(r3, rng, 1)
    *_, p1 = sub.rows(r3, 0.0, q[0], v[0], r3.drift(q[0], v[0]),
                       r3.input_matrix(q[0]), cs.gamma)  # fmt: skip
    np.testing.assert_allclose(ctrl.step(0.0, q[0], v[0]).rows.phi1, p1)


def _family(kind, **kw):
    return make_reference(SimpleNamespace(kind=kind, **kw))


def test_every_reference_family_moves_a_shape_compiled():
    """Moving centres / directions along each compiled family (constant, sines, circle,
    spherical, zyx, spin) at t != 0: compiled equals numpy."""
    rng = np.random.default_rng(8)
    sig = SimpleNamespace(offset=0.3, rate=0.2, terms=[SimpleNamespace(amplitude=0.5,
                          frequency=1.3, phase=0.4)])  # fmt: skip
    circle = _family("circle", axis=[0.2, 0.1, 1.0], half_angle=0.9, phase=0.3, rate=0.7)
    cases = {
        "R3": [_family("constant", point=[0.5, 0.2, 0.1]), _family("sines", x=sig, y=0.1, z=sig)],
        "S2": [_family("constant", point=[0.0, 0.6, 0.8]), circle,
               _family("spherical", theta=sig, phi=sig, frame=None)],
        "SO3": [_family("spin", attitude=exp_so3(np.array([0.1, 0.2, 0.3])),
                        omega=[0.3, -0.2, 0.5]),
                _family("zyx", yaw=sig, pitch=sig, roll=0.2, frame=None),
                _family("constant", attitude=np.eye(3))],
    }  # fmt: skip
    for mname, motion in cases.items():
        man = make_manifold(mname)
        k = len(motion)
        c = man.random_point(rng, k, box=(-np.ones(3), np.ones(3)))
        ball = Ball(man, c, _levels(man, rng, -np.ones(k)), -np.ones(k), motion=tuple(motion))
        shapes: list[Shape] = [ball, _speed(man, rng, 1)]
        if mname == "SO3":  # the S2 families as a pointing direction
            dirs = tuple(cases["S2"])
            shapes.append(Pointing(_unit(rng, 3), _unit(rng, 3), [0.5, 2.5, 0.4],
                                   [-1.0, 1.0, -1.0], motion=dirs))  # fmt: skip
        cs = _set(man, shapes, rng)
        for kind in QP_KINDS:
            fast, slow = _pair(man, cs, rng, kind=kind, bounds=TIGHT)
            served, _, _ = _compare(fast, slow, rng, 40, t_max=8.0)
            assert served >= 20


class _Malformed(Shape):
    """A user-made shape whose kernel_params break the layout contract."""

    name = "malformed"

    def __init__(self, params):
        self.inner = HalfSpace([[1.0, 0.0, 0.0]], [2.0])
        self.sign = self.inner.sign
        self.params = params

    size = property(lambda self: 1)

    def values(self, man, t, q):
        return self.inner.values(man, t, q)

    def rows(self, man, t, q, xi, a0, B, gamma):
        return self.inner.rows(man, t, q, xi, a0, B, gamma)

    def singular_components(self, man):
        return []

    def singular_distance(self, man, t, q):
        return self.inner.singular_distance(man, t, q)

    def boundary_points(self, man, t, index, U):
        return self.inner.boundary_points(man, t, index, U)

    def picture(self, man, t, names):
        return self.inner.picture(man, t, names)

    def kernel_params(self):
        return self.params


@pytest.mark.parametrize(
    "params",
    [
        (np.array([99]), np.zeros((1, 20))),  # a code the kernel does not know
        (np.array([-1]), np.zeros((1, 20))),
        (np.array([K.SH_POINTING]), np.zeros((1, 3))),  # a row too short for its code
        (np.array([K.SH_HALFSPACE, K.SH_HALFSPACE]), np.zeros((2, 4))),  # 2 codes for 1
        (np.array([K.SH_HALFSPACE]), np.zeros(4)),  # not (k, w)
        (np.array([K.SH_HALFSPACE]), np.array([[1.0, 0.0, np.nan, 2.0]])),
    ],
)
def test_malformed_kernel_params_take_the_numpy_path(params):
    rng = np.random.default_rng(4)
    man = make_manifold("R3")
    cs = _set(man, [_Malformed(params), _speed(man, rng, 1)], rng)
    ctrl = gc.Controller(man, cs, random_clf(rng), random_reference("R3", rng))
    assert ctrl._fast is None and "malformed kernel parameters" in ctrl.fast_reason
    # a well-formed user row is compiled and gives the shape's own (numpy) answer
    good = _Malformed((np.array([K.SH_HALFSPACE]), np.array([[1.0, 0.0, 0.0, 2.0]])))
    fast, slow = _pair(man, _set(man, [good, _speed(man, rng, 1)], rng), rng)
    served, _, _ = _compare(fast, slow, rng, 20)
    assert served >= 10
