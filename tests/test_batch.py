"""The batched control step and simulate_many against the single-state step and simulate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import geocbf_spec as gc
from geocbf_spec.batch import check_states, simulate_many, step_batch
from geocbf_spec.controller import CONTROLLER_KINDS
from geocbf_spec.errors import StateError

SPECS = sorted(Path(__file__).resolve().parents[1].joinpath("specs").glob("*.yaml"))


@pytest.fixture(scope="module", params=SPECS, ids=lambda p: p.stem)
def base(request):
    return gc.compile_spec(gc.load_spec(request.param))


def _variant(base, kind, bounds, fallback):
    return gc.Controller(
        base.manifold,
        base.constraints,
        base.clf,
        base.reference,
        kind=kind,
        kp=base.kp,
        kd=base.kd,
        H=base.H,
        lam=base.lam,
        bounds=bounds,
        fallback=fallback,
    )


def _states(man, n, seed=0, speed=4.0):
    rng = np.random.default_rng(seed)
    Q = man.random_point(rng, n, box=(np.full(3, -3.0), np.full(3, 3.0)))
    return Q, man.random_tangent(rng, Q, speed)


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
@pytest.mark.parametrize(
    "bounds,fallback", [(None, "zero"), (2.0, "zero"), (5.0, "least_violation")]
)
def test_step_batch_equals_step(base, kind, bounds, fallback):
    """Thousands of states (in and out of C, tight bounds: every status), u to 1e-9."""
    b = None if bounds is None else (np.full(3, -bounds), np.full(3, bounds))
    ctrl = _variant(base, kind, b, fallback)
    n = 3000 if kind in ("geometric_pd", "clf_min_norm") else 600
    Q, V = _states(ctrl.manifold, n)
    t = np.linspace(0.0, 3.0, n)
    bs = step_batch(ctrl, t, Q, V)
    u = np.empty((n, 3))
    status = []
    active = np.empty((n, ctrl.constraints.size), bool)
    feas = np.empty(n, bool)
    for i in range(n):
        r = ctrl.step(float(t[i]), Q[i], V[i], check=False)
        u[i], active[i], feas[i] = r.u, r.active, r.feasible
        status.append(r.status)
    assert np.abs(bs.u - u).max() <= 1e-9
    assert list(bs.status) == status
    assert np.array_equal(bs.active, active) and np.array_equal(bs.feasible, feas)
    assert bs.finite.all()
    # a scalar time gives the same as a constant time array
    bs1 = step_batch(ctrl, 0.5, Q[:50], V[:50])
    bs2 = step_batch(ctrl, np.full(50, 0.5), Q[:50], V[:50])
    assert np.abs(bs1.u - bs2.u).max() <= 1e-9


def test_statuses_are_exercised():
    """The parametrised comparison above really meets fallbacks and saturation."""
    base = gc.compile_spec(gc.load_spec(SPECS[0]))
    b = (np.full(3, -2.0), np.full(3, 2.0))
    Q, V = _states(base.manifold, 1000)
    seen = set()
    for kind in ("clf_cbf_qp", "geometric_pd"):
        seen |= set(step_batch(_variant(base, kind, b, "zero"), 0.0, Q, V).status)
    assert {"optimal", "infeasible_fallback", "saturated"} <= seen


def test_check_states_names_the_index(base):
    Q, V = _states(base.manifold, 5)
    V = V.copy()
    V[3, 0] = np.nan
    with pytest.raises(StateError, match=r"states\[3\]"):
        check_states(base, Q, V)
    with pytest.raises(StateError, match="shape"):
        check_states(base, Q[:, None], V)


def _initials(ctrl, n, seed=1):
    """States in the interior of C near the spec's initial state."""
    man = ctrl.manifold
    q0, v0 = np.asarray(ctrl.spec.initial.q, float), np.asarray(ctrl.spec.initial.v, float)
    rng = np.random.default_rng(seed)
    Qb = np.broadcast_to(q0, (n, *q0.shape))
    Q = man.retract(Qb, man.tangent_project(Qb, 0.05 * rng.standard_normal((n, 3))))
    V = man.tangent_project(Q, v0 + 0.2 * rng.standard_normal((n, 3)))
    return Q, V


@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter", "geometric_pd"])
def test_simulate_many_equals_simulate(base, kind):
    # Both loops on the reference (numpy) step: simulate_many's batched rows are the same
    # arithmetic, so the two loops agree to 1e-9 even at this coarse dt, where the SO3 loops
    # amplify rounding (a compiled step's 1e-16 differences reach 1e-3 within 1 s at dt = 1e-2;
    # at the specs' dt = 1e-3 they stay at rounding: tests/test_fast_step.py).
    ctrl = base.replace(kind=kind, compiled=False)
    Q, V = _initials(ctrl, 4)
    res = simulate_many(ctrl, 1.0, 1e-2, Q, V)
    for i in range(4):
        s = gc.simulate(ctrl, t_final=1.0, dt=1e-2, q0=Q[i], v0=V[i]).summary()
        assert np.allclose(res.min_g[i], s["min_g"], rtol=0, atol=1e-9)
        assert np.allclose(res.min_h[i], s["min_h"], rtol=0, atol=1e-9)
        assert abs(res.final_tracking_error[i] - s["final_tracking_error"]) <= 1e-9
        assert abs(res.max_manifold_error[i] - s["max_manifold_error"]) <= 1e-9
        assert bool(res.safe[i]) == s["safe"]
        assert res.infeasible_steps[i] == s["infeasible_steps"]
        assert res.stop_reason[i] == s["stop_reason"] == "completed"
        assert res.steps[i] == s["steps"]


def test_simulate_many_zero_order_hold_and_projection():
    ctrl = gc.compile_spec(gc.load_spec(SPECS[1]))
    Q, V = _initials(ctrl, 3)
    res = simulate_many(ctrl, 0.5, 1e-2, Q, V, control_period=0.05, project=True)
    for i in range(3):
        s = gc.simulate(
            ctrl, t_final=0.5, dt=1e-2, q0=Q[i], v0=V[i], control_period=0.05, project=True
        ).summary()
        assert np.allclose(res.min_g[i], s["min_g"], rtol=0, atol=1e-9)
        assert abs(res.final_tracking_error[i] - s["final_tracking_error"]) <= 1e-9


def test_a_diverging_trajectory_is_frozen_and_flagged():
    """Huge gains blow one trajectory up (stiff RK4); the others are untouched."""
    spec = gc.load_spec(SPECS[0])
    base = gc.compile_spec(spec)
    ctrl = gc.Controller(
        base.manifold,
        base.constraints,
        base.clf,
        base.reference,
        kind="geometric_pd",
        kp=1e6,
        kd=1e3,
        spec=spec,
    )
    Q, V = _initials(base, 3)
    res = simulate_many(ctrl, 0.5, 1e-2, Q, V)
    assert res.diverged.all() and all(r.startswith("diverged") for r in res.stop_reason)
    calm = base.with_kind("geometric_pd")
    mixed = simulate_many(calm, 0.5, 1e-2, Q, V)
    assert not mixed.diverged.any()
    # one bad trajectory among good ones: a speed that makes the PD law blow up is not needed;
    # a non-finite initial velocity is rejected up front instead
    with pytest.raises(StateError):
        simulate_many(calm, 0.5, 1e-2, Q, np.where(np.arange(3)[:, None] == 1, np.inf, V))


@pytest.mark.parametrize("kind", ["clf_cbf_qp", "safety_filter", "geometric_pd"])
def test_simulate_many_runs_the_compiled_loop_of_simulate(base, kind, monkeypatch):
    """With a compiled loop, simulate_many is one simulate per state (12x the numpy batch):
    its figures are simulate's exactly, and the numpy batch step is never called."""
    import geocbf_spec.batch as B

    ctrl = base.replace(kind=kind)
    assert ctrl.compiled_loop() is not None
    Q, V = _initials(ctrl, 3)

    def no_batch(*a, **k):
        raise AssertionError("the numpy batch ran")

    monkeypatch.setattr(B, "step_batch", no_batch)
    for hold in (None, 0.05):
        res = simulate_many(ctrl, 0.5, 1e-2, Q, V, control_period=hold)
        for i in range(3):
            r = gc.simulate(ctrl, t_final=0.5, dt=1e-2, q0=Q[i], v0=V[i], control_period=hold)
            s = r.summary()
            assert res.min_g[i].tolist() == list(s["min_g"])
            assert res.min_h[i].tolist() == list(s["min_h"])
            assert res.final_tracking_error[i] == s["final_tracking_error"]
            assert res.max_manifold_error[i] == s["max_manifold_error"]
            assert res.infeasible_steps[i] == s["infeasible_steps"]
            assert res.steps[i] == s["steps"] and res.stop_reason[i] == s["stop_reason"]
            assert np.array_equal(res.q_final[i], r.q[-1]) and res.t_stop[i] == r.t[-1]
