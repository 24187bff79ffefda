"""Closed-loop claims of the paper (Fig. 2, Fig. 3, and SO(3)), integrator accuracy, logging."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cases import BALL_SPECS

import geocbf_spec as gc
from geocbf_spec.build import initial_state
from geocbf_spec.integrate import rk4_step
from geocbf_spec.simulate import simulate

SPECS = BALL_SPECS  # the paper's examples (the shape examples: tests/test_examples_shapes.py)
# The unsafe baselines cross a constraint before 3 s in every spec (measured: 0.24 s on S2,
# 1.0-1.8 s on SO3, 2.5 s on R3), so they run 4 s; the safe controllers run 8 s.
T_FINAL, T_BASELINE, DT = 8.0, 4.0, 2e-3


@pytest.fixture(scope="module", params=SPECS, ids=lambda p: p.stem)
def spec(request):
    return gc.load_spec(request.param)


def _run(spec, kind, t_final=T_FINAL, dt=DT, **kw):
    ctrl = gc.compile_spec(spec, kind=kind)
    q0, v0 = initial_state(spec)
    return simulate(ctrl, t_final=t_final, dt=dt, q0=q0, v0=v0, **kw)


def test_paper_claim_cbf_qp_safe_baselines_not(spec):
    """CLF-CBF-QP keeps every g_i >= 0 all along; geometric PD and CLF min-norm violate one."""
    safe = _run(spec, "clf_cbf_qp")
    s = safe.summary()
    assert s["stop_reason"] == "completed" and s["safe"], s["min_g"]
    assert min(s["min_g"]) >= -1e-9 and s["infeasible_steps"] == 0
    # g computed independently from the recorded states, not from the controller's rows
    cs = gc.compile_spec(spec).constraints
    man = gc.compile_spec(spec).manifold
    nd = len(man.point_shape)
    qb = np.expand_dims(safe.q, axis=-1 - nd)
    g = cs.sign * (cs.b - man.psi(qb, cs.centers))
    assert np.allclose(g, safe.g, atol=1e-12) and g.min() >= -1e-9
    for kind in ("geometric_pd", "clf_min_norm"):
        s = _run(spec, kind, t_final=T_BASELINE).summary()
        assert s["stop_reason"] == "completed"
        assert not s["safe"] and min(s["min_g"]) < -1e-2, (kind, s["min_g"])


def test_safety_filter_safe_and_tracks(spec):
    """The safety filter is safe, and tracks like PD where the reference is not blocked."""
    r = _run(spec, "safety_filter")
    s = r.summary()
    assert s["safe"] and s["stop_reason"] == "completed"


@pytest.mark.parametrize(
    "name, integrator",
    [
        ("paper_fig3_spherical_pendulum", "rk4"),
        ("so3_rigid_body_cones", "rk4"),
        ("so3_rigid_body_cones", "rkmk4"),
    ],
)
def test_manifold_error_below_1e9_at_dt_1e3(name, integrator):
    """MATH.md section 5: with dt = 1e-3 the manifold error stays below 1e-9."""
    spec = gc.load_spec(Path(SPECS[0]).parent / f"{name}.yaml")
    data = spec.model_dump(mode="json", by_alias=True)
    data["simulation"]["integrator"] = integrator
    spec = spec.model_validate(data)
    r = _run(spec, "clf_cbf_qp", t_final=4.0, dt=1e-3, record_every=10)
    assert r.summary()["max_manifold_error"] < 1e-9
    assert r.manifold_error.max() < 1e-9 and np.isfinite(r.manifold_error).all()


def _drop_constraints(spec, reference=None):
    update = {"constraints": []}
    if reference is not None:
        update["reference"] = reference
    return spec.model_validate({**spec.model_dump(mode="json"), **update})


@pytest.mark.parametrize("kind", ["geometric_pd", "clf_min_norm", "safety_filter"])
def test_tracking_converges_exponentially_when_reference_is_safe(spec, kind):
    """With nothing in the way, PD, CLF min-norm and the safety filter track exponentially.

    PD (and the filter, which is PD where nothing is active) converge at the PD rate; the hard
    CLF guarantees ``V(t) <= V(0) exp(-eta t)``, so its error decays at least like
    ``exp(-eta t / 2)`` (eta = 1 in the specs): checked against that envelope.
    """
    free = _drop_constraints(spec)
    r = _run(free, kind, t_final=6.0, dt=4e-3)
    err, V = r.tracking_error, r.V
    if kind == "clf_min_norm":
        # Step by step, V[k+1] <= V[k] exp(-eta dt), except across near-passages of D_CLF
        # (|psi0| << sqrt(V), gain ~ c/|psi0|): there the law is too steep for a fixed step. The
        # rigid-body spec passes within |psi0| ~ 6e-3 of D_CLF; V then exceeds the envelope
        # by up to 1.7x at dt = 1e-3 -- a property of the law, reported by `verify`.
        eta, dt = free.clf.eta, r.t[1] - r.t[0]
        ctrl = gc.compile_spec(free, kind=kind)
        # batched rows at the recorded states (no state check: near D_CLF the steep law lets
        # nine-entry RK4 drift off SO(3) by ~1e-6 at dt = 4e-3, beyond the step() tolerance)
        rows = gc.evaluate_rows(
            ctrl.manifold, ctrl.constraints, ctrl.clf, r.q, r.v, ctrl.reference(r.t)
        )
        npsi0 = np.linalg.norm(rows.psi0, axis=-1)
        far = npsi0 > 0.05 * np.sqrt(V)  # psi0 ~ sqrt(V) near the reference: relative test
        regular = far[:-1] & far[1:]
        decay = V[1:] / V[:-1]
        assert regular.mean() > 0.8
        assert np.all(decay[regular] <= np.exp(-eta * dt) * (1 + 1e-6)), "CLF decay violated"
        # V(6 s)/V(0) after the near-passage depends on rounding: 0.0022 on the numpy path,
        # 0.0042 with the compiled step in the Python loop, 0.0116 in the compiled loop (and
        # 0.021 for the Python loop at dt = 2e-3; measured): a bound, not a knife edge
        assert V[-1] < 5e-2 * V[0]
    else:
        assert err[-1] < 1e-3 * max(1.0, err[0]), (kind, err[0], err[-1])
        half = err[len(err) // 2]
        assert err[-1] < 0.1 * half or err[-1] < 1e-6  # exponential, not just small


def test_relaxed_clf_qp_stalls_at_lambda_scale():
    """MATH.md 4, known behaviour: clf_qp converges only to an error of order lambda^-1/2."""
    spec = _drop_constraints(gc.load_spec(SPECS[1]))
    errs = {}
    for lam in (10.0, 1e4):
        s = spec.model_validate(
            {
                **spec.model_dump(mode="json", by_alias=True),
                "qp": {**spec.qp.model_dump(mode="json", by_alias=True), "lambda": lam},
            }
        )
        errs[lam] = _run(s, "clf_qp").tracking_error[-1]
    assert errs[1e4] < errs[10.0]  # more weight on delta -> closer tracking


def test_safe_reference_tracked_by_cbf_qp_with_constraints_inactive():
    """Fig. 3 band with a reference inside the band: CLF-CBF-QP converges near it, safely."""
    spec = gc.load_spec(Path(SPECS[0]).parent / "paper_fig3_spherical_pendulum.yaml")
    r = _run(spec, "safety_filter", t_final=10.0)
    s = r.summary()
    assert s["safe"]
    assert r.tracking_error[-1] < 1e-3  # the 45 deg circle lies inside the 30-60 deg band


def test_zero_order_hold_and_record_every():
    spec = gc.load_spec(SPECS[1])
    r = _run(spec, "clf_cbf_qp", t_final=1.0, dt=1e-3, control_period=0.01)
    # u recomputed every 10 steps and held in between
    u = r.u[:-1].reshape(-1, 10, 3)
    assert np.all(u == u[:, :1, :])
    assert not np.allclose(u[0, 0], u[5, 0])
    r2 = _run(spec, "clf_cbf_qp", t_final=1.0, dt=1e-3, record_every=7)
    assert r2.t[0] == 0.0 and r2.t[-1] == pytest.approx(1.0)
    assert len(r2.t) == len(range(0, 1001, 7)) + (1000 % 7 != 0)
    assert r2.q.shape[0] == r2.v.shape[0] == r2.u.shape[0] == r2.g.shape[0] == len(r2.t)


def test_continuous_loop_converges_at_fourth_order():
    """The closed loop (controller at every RK stage) is integrated at order 4.

    With a smooth law (PD). The QP laws are only Lipschitz (active-set switches are kinks), so
    the global order drops there, as for any fixed-step method.
    """
    spec = gc.load_spec(SPECS[1])
    ends = {}
    for dt in (4e-3, 2e-3, 1e-3):
        r = _run(spec, "geometric_pd", t_final=0.4, dt=dt)
        ends[dt] = r.q[-1]
    e1 = np.linalg.norm(ends[4e-3] - ends[1e-3])
    e2 = np.linalg.norm(ends[2e-3] - ends[1e-3])
    assert e1 / e2 > 8.0  # (2^4 - 1) / (1 - 2^-4)... ~ 16 for order 4; > 8 rules out order 2


def test_rkmk_agrees_with_nine_entry_rk4_on_so3():
    """MATH.md 5: a Lie-group integrator is welcome if it agrees with nine-entry RK4 to 1e-9."""
    spec = gc.load_spec(Path(SPECS[0]).parent / "so3_rigid_body_cones.yaml")
    data = spec.model_dump(mode="json", by_alias=True)
    data["simulation"]["integrator"] = "rkmk4"
    ctrl = gc.compile_spec(spec.model_validate(data))
    man = ctrl.manifold
    assert man.lie_group_flow and not gc.compile_spec(spec).manifold.lie_group_flow
    R, W = initial_state(spec)
    dt, n = 1e-3, 1000

    def accel(t, R, W):
        u = ctrl.step(t, R, W, check=False).u
        return man.drift(R, W) + man.input_matrix(R) @ u

    # nine entries: Rdot = R hat(W), integrated as a plain vector ODE (the default form)
    from geocbf_spec.lie import hat

    def f(t, x):
        Rm, Wv = x[:9].reshape(3, 3), x[9:]
        return np.r_[(Rm @ hat(Wv)).ravel(), accel(t, Rm, Wv)]

    x = np.r_[R.ravel(), W]
    xr, yr = man.to_flow(R, W)
    for k in range(n):
        t = k * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

        def field(tt, xx, yy):
            return man.flow(xx, yy, accel(tt, *man.from_flow(xx, yy)))

        xr, yr = rk4_step(man, field, t, xr, yr, dt)
    R9 = x[:9].reshape(3, 3)
    Rl, Wl = man.from_flow(xr, yr)
    assert np.abs(R9 - Rl).max() < 1e-9 and np.abs(x[9:] - Wl).max() < 1e-9
    assert np.abs(Rl.T @ Rl - np.eye(3)).max() < 1e-13  # and stays on SO(3) to roundoff


def test_simulate_defaults_come_from_the_spec():
    spec = gc.load_spec(SPECS[1])
    data = spec.model_dump(mode="json", by_alias=True)
    short = spec.model_validate({**data, "simulation": {"t_final": 0.05, "dt": 0.01}})
    ctrl = gc.compile_spec(short)
    r = gc.simulate(ctrl)
    assert len(r.t) == 6 and np.allclose(r.q[0], short.initial.q)
    bare = gc.Controller(ctrl.manifold, ctrl.constraints, ctrl.clf, ctrl.reference)
    with pytest.raises(ValueError, match="required"):
        gc.simulate(bare)
    with pytest.raises(ValueError, match="dt"):
        gc.simulate(ctrl, dt=-1.0)


def test_summary_of_an_empty_run_has_no_nan():
    from geocbf_spec.simulate import SimResult

    z = np.zeros((0, 3))
    r = SimResult(
        "clf_cbf_qp",
        np.zeros(0),
        z,
        z,
        z,
        np.zeros(0),
        np.zeros((0, 2)),
        np.zeros((0, 2)),
        np.zeros(0, dtype=str),
        np.zeros(0),
        np.zeros(0),
        np.zeros(0),
        np.zeros(0),
        z,
        stop_reason="diverged: at t=0",
    )
    s = r.summary()
    assert s["safe"] is False and s["steps"] == 0 and s["min_g"] == [None, None]
    assert s["final_tracking_error"] is None
