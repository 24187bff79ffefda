"""geocbf_spec.testing strategies: what each one promises about the states it draws."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, find, given, settings
from hypothesis import strategies as st

from geocbf_spec.lie import rotation_residual
from geocbf_spec.testing import Case, SpecHarness

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))
FAST = settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
# ``find`` without hypothesis' explain phase (after shrinking the found state it re-draws the
# strategy only to say which parts of it did not matter); the shrunk state is the same
FOUND = settings(FAST, phases=tuple(p for p in Phase if p is not Phase.explain))
_H: dict[Path, SpecHarness] = {}


def harness(path: Path) -> SpecHarness:
    if path not in _H:
        _H[path] = SpecHarness.from_path(path)
    return _H[path]


def _on_manifold(H: SpecHarness, case: Case) -> None:
    man = H.ctrl.manifold
    assert case.q.shape == man.point_shape and case.v.shape == (3,)
    assert float(man.residual(case.q, case.v)) <= 1e-12
    assert 0.0 <= case.t <= H.strategies.t_final


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.stem)
def test_state_strategies_keep_their_promises(spec):
    H = harness(spec)
    ss = H.strategies

    @FAST
    @given(st.data())
    def run(data):
        c = data.draw(ss.safe_states())
        _on_manifold(H, c)
        assert ss.in_C(c.q, c.v, c.t), c
        b = data.draw(ss.boundary_states())
        _on_manifold(H, b)
        assert ss.in_C(b.q, b.v, b.t), b
        g, h, _ = ss.gh_of(b.q, b.v, b.t)
        # within 1e-3 (geodesic) of a level set: |g| <= 1e-3 * |dPsi| (R3: up to radius 3)
        assert min(g.min(), h.min()) <= 4e-3 * (1 + np.linalg.norm(b.v)), b
        d = data.draw(ss.singular_states())
        _on_manifold(H, d)
        rows = H.ctrl.evaluate(d.t, d.q, d.v)
        if d.label == "near_D[clf]":
            # psi0 = B^T (M e_v + eps e_q) is (nearly) zero on D_CLF
            assert np.linalg.norm(rows.psi0) <= 2e-3
        else:
            assert np.linalg.norm(rows.phi0, axis=-1).min() <= 2e-3 * H.ctrl.manifold.M.max()
        a = data.draw(ss.states())
        _on_manifold(H, a)

    run()


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.stem)
def test_special_points_are_drawn_and_shrunk_to(spec):
    """Poles/antipodes, identity and pi-rotations, centres are reachable; the first special
    point (the spec's initial configuration) is what a failing point shrinks to."""
    H = harness(spec)
    ss = H.strategies
    man = H.ctrl.manifold
    q = find(ss.points(), lambda q: True, settings=FAST)
    assert np.allclose(q, ss.specials[0])
    if man.name == "S2":
        for pole in ([0, 0, 1.0], [0, 0, -1.0]):
            assert any(np.allclose(p, pole) for p in ss.specials)
    if man.name == "SO3":
        assert any(np.allclose(p, np.eye(3)) for p in ss.specials)
        assert any(np.isclose(np.trace(p), -1.0) for p in ss.specials)  # a pi-rotation
        for p in ss.specials:
            assert rotation_residual(p) < 1e-12
    if H.ctrl.constraints.fixed_balls:  # the centres of fixed balls are special points
        for c in H.ctrl.constraints.centers:
            assert any(np.allclose(p, c) for p in ss.specials)


def test_boundary_states_reach_every_constraint_boundary():
    H = harness(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    ss = H.strategies
    for i, name in enumerate(H.ctrl.constraints.names):
        c = find(
            ss.boundary_states(),
            lambda c, i=i: abs(float(ss.gh_of(c.q, c.v, c.t)[0][i])) < 1e-3,
            settings=settings(FOUND, max_examples=200),
        )
        assert name in c.label or abs(float(ss.gh_of(c.q, c.v, c.t)[0][i])) < 1e-3


def test_pull_into_G_and_shrink_into_H_construct_C():
    H = harness(ROOT / "specs" / "paper_fig2_point_mass.yaml")
    ss = H.strategies
    q_out = np.array([0.1, 0.0, 0.0])  # inside the keep-out ball
    q = ss.pull_into_G(q_out)
    g = ss.g_of(q)
    assert np.all(g > 0) and g.min() < 1e-9  # on the boundary, from the inside
    v = ss.shrink_into_H(q, np.array([-5.0, 0.0, 0.0]))  # heading into the obstacle
    assert ss.in_C(q, v)


def test_case_repr_is_replayable():
    c = Case(0.5, np.array([1.0, 2.0, 3.0]), np.zeros(3), {"u": np.ones(3)}, "in_C")
    r = repr(c)
    assert "q=[1.0, 2.0, 3.0]" in r and "params={'u': [1.0, 1.0, 1.0]}" in r
    back = Case.from_kwargs(**c.as_kwargs())
    assert back.t == c.t and np.array_equal(back.q, c.q)
    assert np.array_equal(back.params["u"], np.ones(3))


def test_times_and_inputs_stay_in_range():
    H = harness(ROOT / "specs" / "so3_rigid_body_cones.yaml")
    ss = H.strategies

    @FAST
    @given(ss.times(), ss.inputs(), ss.rotations())
    def run(t, u, R):
        assert 0.0 <= t <= ss.t_final
        assert np.all(u >= ss.u_box[0]) and np.all(u <= ss.u_box[1])
        assert rotation_residual(R) < 1e-12

    run()


def test_ray_crossing_brackets_then_bisects_from_the_positive_side():
    from geocbf_spec.testing.strategies import ray_crossing

    calls = []

    def f(s):
        calls.append(s)
        return 9.0 - s * s  # crosses 0 at s = 3

    s = ray_crossing(f, 1e-2, 48)
    assert s is not None and f(s) > 0.0 and 3.0 - 1e-9 < s < 3.0
    assert calls[:3] == [1e-2, 2e-2, 4e-2]  # doubling from hi first
    assert ray_crossing(lambda s: 1.0, 1.0, 10) is None  # never falls below 0
    # f = 0 on (0, 1) and < 0 from 1 on: a zero is not kept (the point returned has f > 0)
    assert ray_crossing(lambda s: -1.0 if s >= 1.0 else (0.0 if s > 0 else 1.0), 1.0, 10) == 0.0


def test_products_and_single_bodies_share_the_basic_strategies():
    from geocbf_spec.testing.product import ProductStrategies
    from geocbf_spec.testing.strategies import CaseStrategies, SpecStrategies

    for cls in (ProductStrategies, SpecStrategies):
        assert issubclass(cls, CaseStrategies)
        for name in ("times", "inputs", "with_params"):
            assert name not in vars(cls), (cls, name)  # one copy, in CaseStrategies
