"""geocbf_spec.testing properties: they hold on every example spec, and each one can FAIL.

A property that cannot fail is a defect: every property is run under a planted fault (a spec
whose controller ignores the constraints, or a test double of the controller, its rows, its QP
backend or its manifold) and must raise a PropertyFailure whose case replays from plain lists.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

import geocbf_spec.controller as controller_mod
from geocbf_spec.controller import Controller
from geocbf_spec.fast import FastStep
from geocbf_spec.manifolds import S2
from geocbf_spec.rows import ConstraintSet
from geocbf_spec.testing import (
    PROPERTIES,
    TOL,
    Case,
    PropertyFailure,
    SpecHarness,
    rebuild,
    replay,
    run_property,
)

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.yaml"))
DATA = ROOT / "tests" / "data" / "testing"
R3_SPEC = ROOT / "specs" / "paper_fig2_point_mass.yaml"
S2_SPEC = ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml"
SO3_SPEC = ROOT / "specs" / "so3_rigid_body_cones.yaml"
FAST = dataclasses.replace(TOL, horizon=0.12)  # shorter closed loops keep the suite fast
# failing closed loops are re-run many times while hypothesis shrinks: shorter still
FAIL = dataclasses.replace(TOL, horizon=0.05, manifold_horizon=0.005)
SIMULATING = {"manifold_invariants", "forward_invariance", "h_scaling_safety"}

_HARNESS: dict[Path, SpecHarness] = {}


def harness(path: Path) -> SpecHarness:
    if path not in _HARNESS:
        _HARNESS[path] = SpecHarness.from_path(path)
    return _HARNESS[path]


# hypothesis' explain phase (after shrinking a failure: which parts of the case did not
# matter) cost about 95 % of a planted-fault test; the shrunk case, which the tests check, stays
NO_EXPLAIN = tuple(p for p in Phase if p is not Phase.explain)


def quick(n: int) -> settings:
    return settings(
        max_examples=n,
        phases=NO_EXPLAIN,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
        print_blob=False,
        report_multiple_bugs=False,
    )


def test_every_property_is_registered_with_a_docstring():
    assert len(PROPERTIES) == 11
    for p in PROPERTIES.values():
        assert p.doc, p.name


@pytest.mark.parametrize("spec", SPECS, ids=lambda p: p.stem)
@pytest.mark.parametrize("prop", list(PROPERTIES))
def test_properties_hold_on_example_specs(spec, prop):
    n = 2 if prop in SIMULATING else 5
    if prop == "safety_filter_passthrough":
        # applies only where PD's input is strictly inside the box with no row active: a
        # minority of states on a spec with tight thrust bounds (drone_room), so draw more
        n = 40
    counts = run_property(harness(spec), prop, quick(n), tol=FAST)
    assert counts["examples"] >= 1


# ------------------------------------------------------------------------ planted faults
def _fails(H: SpecHarness, prop: str, n: int = 30, tol=FAIL, strategy=None) -> PropertyFailure:
    """Run ``prop`` expecting a failure; check the report and that the case replays."""
    with pytest.raises(PropertyFailure) as ei:
        run_property(H, prop, quick(n), tol=tol, strategy=strategy)
    exc = ei.value
    msg = str(exc)
    assert f"geocbf property {prop!r} failed for spec {H.name!r}" in msg
    assert "replay(" in msg and "t=" in msg and "q=[" in msg and "v=[" in msg
    assert exc.case is not None
    again = Case.from_kwargs(**exc.case.as_kwargs())  # plain lists -> the same failure
    with pytest.raises(PropertyFailure):
        PROPERTIES[prop].check(H, again, tol)
    return exc


def _patch_rows(monkeypatch, fn):
    """Replace the rows every controller step/evaluate sees by ``fn(rows)`` (a test double)."""
    real = controller_mod.evaluate_rows

    def broken(*args, **kw):
        return fn(real(*args, **kw))

    monkeypatch.setattr(controller_mod, "evaluate_rows", broken)
    # the compiled step has its own rows (pinned to evaluate_rows by tests/test_fast_step.py):
    # steps must take the reference path to see the planted fault (and controllers built
    # after this call have no one-call C step either)
    monkeypatch.setattr(FastStep, "run", lambda self, *a: None)
    monkeypatch.setattr(FastStep, "lean", property(lambda self: None))


def test_row_consistency_fails_when_phi1_sign_is_flipped(monkeypatch):
    H = SpecHarness.from_path(R3_SPEC)
    _patch_rows(monkeypatch, lambda r: dataclasses.replace(r, phi1=-r.phi1))
    ss = H.strategies  # C-states, one input: the same failure, a smaller tree to shrink
    strategy = ss.with_params(ss.safe_states(), u=st.just(np.array([3.0, -2.0, 1.0])))
    exc = _fails(H, "row_consistency", strategy=strategy)
    assert "dh/dt" in str(exc)


def test_row_consistency_fails_when_psi1_misses_a_term(monkeypatch):
    H = SpecHarness.from_path(R3_SPEC)
    _patch_rows(monkeypatch, lambda r: dataclasses.replace(r, psi1=r.psi1 + 0.1 * r.V))
    ss = H.strategies
    strategy = ss.with_params(ss.safe_states(), u=st.just(np.array([3.0, -2.0, 1.0])))
    assert "dV/dt" in str(_fails(H, "row_consistency", strategy=strategy))


class LeakyS2(S2):
    """An integrated form that leaks off the sphere (as naive RK4 on (q, v) would)."""

    def flow(self, x, y, a):
        dx, dy = super().flow(x, y, a)
        return dx + 1e-3 * x, dy


def test_manifold_invariants_fail_for_a_leaky_flow():
    base = harness(S2_SPEC)
    m = base.ctrl.manifold
    ctrl = rebuild(base.ctrl, manifold=LeakyS2(m.mass, m.length, m.gravity))
    H = SpecHarness(base.spec, ctrl, source=S2_SPEC)
    # every state fails: special points at rest keep the (costly) shrinking short
    strategy = st.sampled_from(H.strategies.specials).map(lambda q: Case(0.0, q, np.zeros(3)))
    exc = _fails(H, "manifold_invariants", n=3, strategy=strategy)
    assert "manifold error" in str(exc)


def _perturb_solver(ctrl: Controller, fn) -> None:
    """Wrap the controller's QP backend: ``fn(result)`` rewrites every result."""
    real = ctrl._qp.solve

    def solve(data):
        return fn(real(data))

    ctrl._qp.solve = solve  # instance attribute: only this controller is affected
    # the compiled step solves without backend.solve: take the wrapped path (a Controller is
    # immutable; this test reaches past that on purpose)
    object.__setattr__(ctrl, "_fast", None)
    object.__setattr__(ctrl, "_lean", None)  # the one-call C step (FastStep.c_step) too


def _nudge(res):
    if res.status == "optimal":
        res.v = res.v + np.array([1e-3, -2e-3, 1e-3])
    return res


def test_qp_optimality_fails_for_a_suboptimal_solver():
    H = SpecHarness.from_path(R3_SPEC)
    _perturb_solver(H.ctrl, _nudge)
    msg = str(_fails(H, "qp_optimality"))
    assert "KKT" in msg or "violates" in msg


def test_backend_agreement_fails_when_one_backend_is_off():
    H = SpecHarness.from_path(S2_SPEC)
    _perturb_solver(H.ctrl, _nudge)  # daqp only; the cvxpy variant is clean
    assert "differ" in str(_fails(H, "backend_agreement", n=10))


def test_cbf_rows_fail_when_optimal_is_claimed_for_zero_feedback():
    H = SpecHarness.from_path(R3_SPEC)

    def zero(res):
        res.v = np.zeros(3)
        return res

    _perturb_solver(H.ctrl, zero)
    assert "violated" in str(_fails(H, "cbf_rows_satisfied"))


@pytest.mark.parametrize("name", ["planted_unsafe_pd", "planted_clf_qp"])
def test_forward_invariance_fails_on_planted_fault_specs(name):
    H = SpecHarness.from_path(DATA / f"{name}.yaml")
    exc = _fails(H, "forward_invariance", n=10)
    assert "left C" in str(exc)
    # the shrunk case is a simple one: hypothesis shrank it to a special point at rest
    assert exc.case is not None and np.allclose(exc.case.v, 0.0)


def test_forward_invariance_fails_when_phi0_sign_is_flipped(monkeypatch):
    # (a flipped phi1 alone is not unsafe here: phi1 ~ 0 at slow boundary states)
    _patch_rows(monkeypatch, lambda r: dataclasses.replace(r, phi0=-r.phi0))
    H = SpecHarness.from_path(R3_SPEC)  # built after the patch: its steps see the fault
    _fails(H, "forward_invariance", n=10)


def test_h_scaling_safety_fails_on_planted_fault_spec():
    H = SpecHarness.from_path(DATA / "planted_unsafe_pd.yaml")
    _fails(H, "h_scaling_safety", n=10)


def test_replay_reproduces_a_printed_failure():
    H = SpecHarness.from_path(DATA / "planted_unsafe_pd.yaml")
    exc = _fails(H, "h_scaling_safety", n=5)
    kw = exc.case.as_kwargs()
    with pytest.raises(PropertyFailure):
        replay(DATA / "planted_unsafe_pd.yaml", "h_scaling_safety", **kw)


@pytest.mark.parametrize("spec", [R3_SPEC, S2_SPEC], ids=lambda p: p.stem)
def test_rotation_equivariance_fails_for_a_world_fixed_bias(monkeypatch, spec):
    """A bias fixed in the world frame (e.g. a hard-coded e3 gravity term) breaks symmetry."""
    H = SpecHarness.from_path(spec)
    bias = np.array([0.3, -0.2, 1.0])
    _patch_rows(monkeypatch, lambda r: dataclasses.replace(r, u_ff=r.u_ff + bias))
    assert "rotated" in str(_fails(H, "rotation_equivariance"))


def test_level_scaling_fails_for_an_inhomogeneous_row(monkeypatch):
    H = SpecHarness.from_path(R3_SPEC)
    _patch_rows(monkeypatch, lambda r: dataclasses.replace(r, phi1=r.phi1 + 1.0))
    _fails(H, "level_scaling_invariance", n=60)


class LastMuController(Controller):
    """A mu-indexing bug: the last constraint's mu is used for every row."""

    def __init__(self, manifold, constraints, *args, **kw):
        cs = constraints
        if cs.size:
            cs = ConstraintSet(
                cs.names, cs.centers, cs.b, cs.sign, cs.gamma, np.full(cs.size, cs.mu[-1])
            )
        super().__init__(manifold, cs, *args, **kw)


def test_redundant_constraint_fails_for_a_mu_indexing_bug():
    base = harness(R3_SPEC)
    ctrl = rebuild(base.ctrl)
    ctrl = LastMuController(
        ctrl.manifold, base.ctrl.constraints, ctrl.clf, ctrl.reference, kind=ctrl.kind,
        kp=ctrl.kp, kd=ctrl.kd, H=ctrl.H, lam=ctrl.lam, bounds=ctrl.bounds, spec=ctrl.spec,
    )  # fmt: skip
    H = SpecHarness(base.spec, ctrl, source=R3_SPEC)
    _fails(H, "redundant_constraint", n=60)


def test_passthrough_fails_when_the_filter_tracks_a_wrong_pd(monkeypatch):
    real = Controller.feedback_pd
    monkeypatch.setattr(Controller, "feedback_pd", lambda self, rows, q: 0.9 * real(self, rows, q))
    monkeypatch.setattr(FastStep, "run", lambda self, *a: None)  # its PD target is compiled
    monkeypatch.setattr(FastStep, "lean", property(lambda self: None))  # and the one-call step
    H = SpecHarness.from_path(S2_SPEC)
    assert "safety filter returns" in str(_fails(H, "safety_filter_passthrough"))


def test_vacuous_runs_are_reported():
    H = harness(R3_SPEC)
    never = dataclasses.replace(PROPERTIES["qp_optimality"], check=lambda h, c, t=TOL: "never")
    with pytest.raises(AssertionError, match="checked nothing"):
        run_property(H, never, quick(6))
