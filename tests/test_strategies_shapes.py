"""Test strategies and properties over every constraint shape (issue 13 item 3).

The strategies draw states near each shape's boundary (its ``boundary_points`` moved along dg)
and near each component of its D (``singular_components``), at a drawn t for moving shapes; the
properties (finite-difference rows of g and h, forward invariance, symmetry where the shape has
one) hold on mixed sets of every shape, and fail on planted faults.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis import strategies as st

from geocbf_spec.reference import ReferenceTrajectory
from geocbf_spec.rows import ConstraintSet, ShapeBlock
from geocbf_spec.shapes import shape_names
from geocbf_spec.shapes.ball import Ball
from geocbf_spec.shapes.base import Shape
from geocbf_spec.testing import TOL, PropertyFailure, SpecHarness, rebuild, run_property
from geocbf_spec.testing import properties as P

ROOT = Path(__file__).resolve().parents[1]
R3_SPEC = ROOT / "specs" / "paper_fig2_point_mass.yaml"
S2_SPEC = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
SO3_SPEC = ROOT / "specs" / "so3_rigid_body_cones.yaml"
FAST = settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
    print_blob=False,
    report_multiple_bugs=False,
)
# ``find`` and the planted-fault runs without hypothesis' explain phase: after shrinking a found
# case it re-draws the strategy hundreds of times only to say which parts of the case did not
# matter (most of these tests' time); the shrunk case, which is what is asserted on, is the same
FOUND = settings(FAST, phases=tuple(p for p in Phase if p is not Phase.explain))
SHORT = dataclasses.replace(TOL, horizon=0.1)


def _line(p0: Any, vel: Any) -> ReferenceTrajectory:
    """A centre moving on a straight line (R3)."""
    p0, vel = np.asarray(p0, float), np.asarray(vel, float)

    def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = p0 + np.asarray(t, float)[..., None] * vel
        return p, np.broadcast_to(vel, p.shape).copy(), np.zeros(p.shape)

    return ReferenceTrajectory("line", fn, True)


def _turning(axis_z: float, w: float, phase: float = 0.0) -> ReferenceTrajectory:
    """A unit vector turning about e3 at the rate ``w`` (an S2 path: p, its velocity, its
    acceleration)."""
    c, s = np.sqrt(1.0 - axis_z**2), axis_z

    def fn(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = w * np.asarray(t, float) + phase
        z = np.zeros_like(a)
        p = np.stack([c * np.cos(a), c * np.sin(a), s + z], axis=-1)
        v = np.stack([-c * w * np.sin(a), c * w * np.cos(a), z], axis=-1)
        acc = np.stack([-c * w * w * np.cos(a), -c * w * w * np.sin(a), z], axis=-1)
        return p, v, acc

    return ReferenceTrajectory("turning", fn, True)


def _cs(names: tuple[str, ...], blocks: tuple[ShapeBlock, ...], gamma: Any, mu: Any) -> Any:
    sign = np.empty(len(names))
    for b in blocks:
        sign[b.index] = b.shape.sign
    return ConstraintSet(names, sign=sign, gamma=np.asarray(gamma, float), mu=mu, blocks=blocks)


def r3_mixed(man: Any) -> ConstraintSet:
    """A room: floor and ceiling, a keep-inside tank, a pillar, a moving intruder, a fixed
    obstacle and a speed limit (the blocks permuted against the user's order)."""
    from geocbf_spec.shapes.euclid import Cylinder, Ellipsoid, HalfSpace
    from geocbf_spec.shapes.speed import Speed

    names = ("floor", "tank", "pillar", "intruder", "ceiling", "rate", "post")
    blocks = (
        ShapeBlock(HalfSpace([[0, 0, -1.0], [0, 0, 2.0]], [1.0, 4.0]), np.array([0, 4])),
        ShapeBlock(Ellipsoid([[0, 0, 0.0]], [[5, 4, 3.0]], [np.eye(3)], [1.0]), np.array([1])),
        ShapeBlock(Cylinder([[0.0, 2.0, 0]], [[0, 0, 1.0]], [0.4], [-1.0]), np.array([2])),
        ShapeBlock(
            Ball(
                man,
                [[4.0, 1.5, 0.2], [0, 0, 0.0]],
                [0.125, 0.5],
                [-1.0, -1.0],
                (_line([4.0, 1.5, 0.2], [-0.4, -0.1, 0.0]), None),
            ),
            np.array([3, 6]),
        ),
        ShapeBlock(Speed([2.5]), np.array([5])),
    )
    return _cs(names, blocks, [2, 2, 2, 2, 2, 0, 2], np.full(7, 10.0))


def so3_mixed(man: Any) -> ConstraintSet:
    """A telescope sun keep-out, an antenna keep-in around a turning direction, an attitude
    ball and a body-rate limit."""
    from geocbf_spec.shapes.pointing import Pointing
    from geocbf_spec.shapes.speed import Speed

    names = ("sun", "antenna", "attitude", "rate")
    point = Pointing(
        [[0, 0, 1.0], [1.0, 0, 0]],
        [[1.0, 0, 0.3], [1.0, 0.0, 0.0]],
        [np.radians(30.0), np.radians(150.0)],
        [-1.0, 1.0],
        (None, _turning(0.0, 0.2)),
    )
    blocks = (
        ShapeBlock(point, np.array([0, 1])),
        ShapeBlock(Ball(man, [np.eye(3)], [1 - np.cos(2.8)], [1.0]), np.array([2])),
        ShapeBlock(Speed([3.0]), np.array([3])),
    )
    return _cs(names, blocks, [1, 1, 1, 0], np.full(4, 5.0))


def s2_mixed(man: Any) -> ConstraintSet:
    """A keep-out cone whose axis turns, a fixed keep-in cone and a speed limit."""
    from geocbf_spec.shapes.speed import Speed

    names = ("keepout", "keepin", "rate")
    ball = Ball(man, [[1.0, 0.0, 0.0], [0, 0, -1.0]], [1 - np.cos(0.3), 1 - np.cos(1.4)],
                [-1.0, 1.0], (_turning(-0.5, 0.4), None))  # fmt: skip
    blocks = (ShapeBlock(ball, np.array([0, 1])), ShapeBlock(Speed([4.0]), np.array([2])))
    return _cs(names, blocks, [2, 2, 0], np.full(3, 10.0))


MIXED = {"R3": (R3_SPEC, r3_mixed), "S2": (S2_SPEC, s2_mixed), "SO3": (SO3_SPEC, so3_mixed)}
_H: dict[str, SpecHarness] = {}


def mixed_harness(which: str) -> SpecHarness:
    """The harness of a spec with its constraints replaced by a mixed set of shapes."""
    if which not in _H:
        base = SpecHarness.from_path(MIXED[which][0])
        cs = MIXED[which][1](base.ctrl.manifold)
        _H[which] = SpecHarness(base.spec, rebuild(base.ctrl, constraints=cs), source="<mixed>")
    return _H[which]


def _shapes(H: SpecHarness) -> set[str]:
    return {b.shape.name for b in H.ctrl.constraints.blocks}


def test_the_mixed_sets_cover_every_registered_shape():
    seen = set().union(*(_shapes(mixed_harness(w)) for w in MIXED))
    assert seen == set(shape_names())
    assert all(mixed_harness(w).ctrl.constraints.moving for w in MIXED)


# ------------------------------------------------------------------------------ strategies
@pytest.mark.parametrize("which", list(MIXED))
def test_states_are_in_C_at_their_time_and_on_the_bundle(which):
    H = mixed_harness(which)
    ss, man = H.strategies, H.ctrl.manifold

    @FAST
    @given(st.data())
    def run(data):
        for strat in (ss.safe_states(), ss.boundary_states()):
            c = data.draw(strat)
            assert float(man.residual(c.q, c.v)) <= 1e-12
            assert 0.0 <= c.t <= ss.t_final
            assert ss.in_C(c.q, c.v, c.t), c

    run()


@pytest.mark.parametrize("which", list(MIXED))
def test_boundary_states_reach_every_constraint_of_every_shape(which):
    """For each constraint a drawn boundary state has its g or h within 1e-3 (scaled) of 0."""
    H = mixed_harness(which)
    ss, cs = H.strategies, H.ctrl.constraints

    for i, name in enumerate(cs.names):

        def near(c, i=i, name=name):
            if f"[{name}]" not in c.label:
                return False
            g, h, _ = ss.gh_of(c.q, c.v, c.t)
            return min(abs(float(g[i])), float(h[i])) <= 2e-3 * (1.0 + np.linalg.norm(c.v))

        c = find(ss.boundary_states(), near, settings=settings(FOUND, max_examples=300))
        assert ss.in_C(c.q, c.v, c.t)


@pytest.mark.parametrize("which", list(MIXED))
def test_singular_states_reach_every_component_of_D(which):
    """Each component of every constraint's D_CBF is drawn, and there ``|phi0_i|`` (the row's
    input part, ``B^T c_i``) is within the perturbation of 0."""
    H = mixed_harness(which)
    ss, cs = H.strategies, H.ctrl.constraints
    labels = {f"near_D[{cs.names[i]}:{comp.label}]" for comp, _s, i in ss.singular}
    assert labels  # every mixed set has a shape with a singular set
    for lab in sorted(labels):
        c = find(
            ss.singular_states(),
            lambda c, lab=lab: c.label == lab,
            settings=settings(FOUND, max_examples=400),
        )
        name = lab[len("near_D[") :].split(":")[0]
        i = cs.names.index(name)
        rows = H.ctrl.evaluate(c.t, c.q, c.v)
        scale = 1.0 + float(np.abs(H.ctrl.manifold.M).max()) + float(np.linalg.norm(c.v))
        assert float(np.linalg.norm(rows.phi0[i])) <= 1e-2 * scale, (lab, c)


def test_moving_shapes_are_sampled_where_they_are_at_t():
    """The intruder moves: safe states at t are in C at t, and some of them are not in C at
    t = 0 (the state was built against the obstacle's position at t, not at 0)."""
    H = mixed_harness("R3")
    ss = H.strategies
    i = H.ctrl.constraints.names.index("intruder")
    seen = []

    @settings(FAST, max_examples=150)
    @given(ss.boundary_states())
    def run(c):
        if "[intruder]" in c.label and c.t > 1.0:
            g = ss.g_of(c.q, c.t)[i]
            g0 = ss.g_of(c.q, 0.0)[i]
            seen.append((g, g0))

    run()
    assert seen and all(g >= 0 for g, _ in seen)
    assert any(abs(g0 - g) > 0.1 for g, g0 in seen)  # the obstacle was elsewhere at t = 0


def test_no_ball_only_attributes_are_used():
    """The strategies never read ``cs.centers``/``cs.b`` (they raise for a non-ball set)."""
    H = mixed_harness("SO3")
    with pytest.raises(Exception, match="blocks"):
        _ = H.ctrl.constraints.centers
    ss = H.strategies  # builds the box, special points and anchors without them
    assert len(ss.specials) > 3


# ------------------------------------------------------------------------------ properties
ALL = list(P.PROPERTIES)


@pytest.mark.parametrize("which", list(MIXED))
@pytest.mark.parametrize("prop", ALL)
def test_properties_hold_on_mixed_shapes(which, prop):
    H = mixed_harness(which)
    n = 3 if P.PROPERTIES[prop].cost > 1 else 8
    counts = run_property(H, prop, settings(FAST, max_examples=n), tol=SHORT)
    assert counts["examples"] >= 1


@pytest.mark.parametrize("which", list(MIXED))
@pytest.mark.parametrize("prop", ["forward_invariance", "rotation_equivariance"])
def test_invariance_and_symmetry_apply_to_mixed_shapes(which, prop):
    """Every shape has its symmetry (``rotated``) and the closed loop stays in C from drawn
    states, moving shapes included: most drawn cases are applicable, none fails."""
    H = mixed_harness(which)
    n = 6 if prop == "forward_invariance" else 25
    counts = run_property(H, prop, settings(FAST, max_examples=n), tol=SHORT)
    assert counts["applicable"] >= n // 2, counts


@pytest.mark.parametrize("which", list(MIXED))
def test_row_consistency_is_applicable_on_every_shape(which):
    """Finite differences of g and h along the flow, with the shapes moving, at many states."""
    H = mixed_harness(which)
    counts = run_property(H, "row_consistency", settings(FAST, max_examples=60), tol=SHORT)
    assert counts["applicable"] >= 30


class _GammaMismatch(Shape):
    """A test double: ``h = (gamma + 1) g + gdot`` while the set says gamma (and phi1 is the
    exact derivative of that h, so dh/dt is consistent: only the g check sees the bug)."""

    def __init__(self, inner: Shape) -> None:
        self.inner = inner
        self.sign = inner.sign
        object.__setattr__(self, "name", inner.name)

    @property
    def size(self) -> int:
        return self.inner.size

    @property
    def moving(self) -> bool:
        return self.inner.moving

    def values(self, man, t, q):
        return self.inner.values(man, t, q)

    def rows(self, man, t, q, xi, a0, B, gamma):
        g, h, p0, p1 = self.inner.rows(man, t, q, xi, a0, B, gamma)
        gdot = h - gamma * g
        return g, h + g, p0, p1 + gdot

    def singular_components(self, man):
        return self.inner.singular_components(man)

    def singular_distance(self, man, t, q):
        return self.inner.singular_distance(man, t, q)

    def boundary_points(self, man, t, index, U):
        return self.inner.boundary_points(man, t, index, U)

    def picture(self, man, t, names):
        return self.inner.picture(man, t, names)


@pytest.mark.parametrize("which", ["R3", "SO3"])
def test_row_consistency_checks_g_per_shape(which):
    """Before: only dh/dt was differenced, so an h built with the wrong gamma passed."""
    base = mixed_harness(which)
    cs = base.ctrl.constraints
    blocks = tuple(
        ShapeBlock(_GammaMismatch(b.shape) if b.shape.relative_degree == 2 else b.shape, b.index)
        for b in cs.blocks
    )
    cs2 = ConstraintSet(cs.names, sign=cs.sign, gamma=cs.gamma, mu=cs.mu, blocks=blocks)
    H = SpecHarness(base.spec, rebuild(base.ctrl, constraints=cs2), source="<mixed>")
    with pytest.raises(PropertyFailure, match=r"dg/dt of constraint .* != h - gamma g"):
        run_property(H, "row_consistency", settings(FOUND, max_examples=20), tol=SHORT)


def test_symmetry_is_skipped_only_for_shapes_without_one(monkeypatch):
    """A shape whose ``rotated`` is None makes rotation_equivariance not applicable, named."""
    H = mixed_harness("R3")
    case = find(P.PROPERTIES["rotation_equivariance"].strategy(H), lambda c: True,
                settings=FOUND)  # fmt: skip
    monkeypatch.setattr(Ball, "rotated", lambda self, *a: None)
    why = P.rotation_equivariance(H, case)
    assert why is not None and "no rotation symmetry for the shape(s) ball" in why


def test_rotation_equivariance_fails_when_a_shape_does_not_move_with_the_rotation(monkeypatch):
    """A ball whose ``rotated`` forgets the centre breaks the symmetry: the property fails."""
    H = mixed_harness("S2")
    monkeypatch.setattr(Ball, "rotated", lambda self, act, Qw, Qb: self)
    with pytest.raises(PropertyFailure, match="rotated"):
        run_property(H, "rotation_equivariance", settings(FOUND, max_examples=60), tol=SHORT)


# ------------------------------------------------------------------------------ testgen
ROOM = """
name: "room \\"A\\"\\n"
system: {manifold: R3, mass: 1.0, gravity: [0.0, 0.0, 0.0]}
reference: {kind: constant, point: [2.0, 0.0, 0.2]}
constraints:
  - {name: kx_floor, shape: halfspace, normal: [0, 0, -1], offset: 1.0, gamma: 2, mu: 10}
  - {name: kx_tank, shape: ellipsoid, center: [0, 0, 0], semi_axes: [5, 4, 3], keep: inside,
     gamma: 2, mu: 10}
  - {name: kx_pillar, shape: cylinder, point: [0, 2, 0], axis: [0, 0, 1], radius: 0.4,
     keep: outside, gamma: 2, mu: 10}
  - {name: kx_intruder, shape: ball, keep: outside, radius: 0.5, gamma: 2, mu: 10,
     center: {kind: sines, x: {offset: 4, rate: -0.4}, y: 1.5, z: 0.2}}
  - {name: kx_rate, shape: speed, max: 2.5, mu: 10}
clf: {alpha: 4.0, eps: 1.0, eta: 1.0}
qp: {H: identity, lambda: 1000.0, input_bounds: null, fallback: zero}
controller: {kind: clf_cbf_qp, kp: 4.0, kd: 3.0}
initial: {q: [2.0, 0.0, 0.0], v: [0.0, 0.0, 0.0]}
simulation: {t_final: 6.0, dt: 0.002, control_period: null, project: false}
"""


def test_testgen_covers_every_shape_with_names_only_as_data(tmp_path):
    import runpy

    from geocbf_spec.testing.testgen import write_module

    spec = tmp_path / "room.yaml"
    spec.write_text(ROOM)
    out = write_module(spec, tmp_path / "test_room.py")
    text = out.read_text()
    assert 'SPEC_SHAPES = ("halfspace", "ellipsoid", "cylinder", "ball", "speed")' in text
    assert "def test_strategies_reach_every_constraint():" in text
    assert "kx_" not in text  # constraint names are never spliced in
    assert "SPEC_NAME = 'room \"A\"\\n'" in text  # the spec's name: one data literal
    ns = runpy.run_path(str(out))
    # the generated test asserts that no constraint is unreached; what it was told is recorded
    # here and checked as well (so a generated test that stopped asserting it is still caught),
    # without a second hypothesis search of every constraint
    ss, seen = ns["H"].strategies, []
    unreached = ss.unreached
    ss.unreached = lambda *a, **kw: seen.append(unreached(*a, **kw)) or seen[-1]
    ns["test_strategies_reach_every_constraint"]()  # boundary states near each constraint
    assert seen == [[]]


class _StillCentre(Ball):
    """A test double: a moving ball whose rows treat the centre as still at each instant
    (``xi_p = a_p = 0``: the obstacle's velocity is missing from h and phi1) while g moves."""

    def rows(self, man, t, q, xi, a0, B, gamma):
        frozen = Ball(man, np.asarray(self.positions(t)), self.b, self.sign)
        return frozen.rows(man, t, q, xi, a0, B, gamma)


@pytest.mark.parametrize("which", ["R3", "S2"])
def test_row_consistency_sees_a_moving_shape_whose_rows_ignore_its_motion(which):
    base = mixed_harness(which)
    cs = base.ctrl.constraints
    blocks = tuple(
        ShapeBlock(_StillCentre(b.shape.man, b.shape.centers, b.shape.b, b.shape.sign,
                                b.shape.motion), b.index)
        if isinstance(b.shape, Ball) and b.shape.moving else b
        for b in cs.blocks
    )  # fmt: skip
    cs2 = ConstraintSet(cs.names, sign=cs.sign, gamma=cs.gamma, mu=cs.mu, blocks=blocks)
    H = SpecHarness(base.spec, rebuild(base.ctrl, constraints=cs2), source="<mixed>")
    with pytest.raises(PropertyFailure, match=r"d[gh]/dt of constraint '(intruder|keepout)'"):
        run_property(H, "row_consistency", settings(FOUND, max_examples=60), tol=SHORT)


def test_level_scaling_applies_at_rest_with_a_speed_limit():
    """Before: speed's row is exactly 0 at v = 0 (its D), so every state at rest was "within
    1e-6 of D" and not applicable; an exactly-zero row stays exactly zero when scaled."""
    from geocbf_spec.testing import Case

    H = mixed_harness("R3")
    q0 = np.asarray(H.spec.initial.q, dtype=float)
    case = Case(0.0, q0, np.zeros(3), {"c": 3.0}, "rest")
    assert float(np.linalg.norm(H.ctrl.evaluate(0.0, q0, np.zeros(3)).phi0, axis=-1).min()) == 0
    assert P.level_scaling_invariance(H, case) is None
