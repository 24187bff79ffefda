"""Controllers on real rows: every spec compiles; the laws of MATH.md section 4; backends agree."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cases import BALL_SPECS

import geocbf_spec as gc
from geocbf_spec.build import build_clf, build_constraints, build_manifold
from geocbf_spec.errors import StateError
from geocbf_spec.manifolds import dot
from geocbf_spec.rows import pd_feedback

SPECS = sorted(Path(__file__).resolve().parents[1].joinpath("specs").glob("*.yaml"))


@pytest.fixture(scope="module", params=SPECS, ids=lambda p: p.stem)
def spec(request):
    return gc.load_spec(request.param)


def states_in_C(ctrl, rng, n, speed=3.0, box=3.0):
    """Random states with every g_i >= 0 and h_i >= 0 (rejection sampling)."""
    man = ctrl.manifold
    out_q, out_v = [], []
    while sum(len(q) for q in out_q) < n:
        q = man.random_point(rng, 4 * n, box=(np.full(3, -box), np.full(3, box)))
        v = man.random_tangent(rng, q, speed)
        R = gc.evaluate_rows(
            man, ctrl.constraints, ctrl.clf, q, v, ctrl.reference(np.zeros(len(q)))
        )
        keep = np.all(R.g >= 0, axis=-1) & np.all(R.h >= 0, axis=-1)
        out_q.append(q[keep])
        out_v.append(v[keep])
    return np.concatenate(out_q)[:n], np.concatenate(out_v)[:n]


def test_every_spec_loads_compiles_and_evaluates(spec):
    ctrl = gc.compile_spec(spec)
    q0, v0 = np.asarray(spec.initial.q), np.asarray(spec.initial.v)
    rows = ctrl.evaluate(0.0, q0, v0)
    l = len(spec.constraints)
    assert np.shape(rows.V) == () and rows.psi0.shape == (3,) and np.shape(rows.psi1) == ()
    assert rows.u_ff.shape == (3,) and rows.g.shape == (l,) and rows.h.shape == (l,)
    assert rows.phi0.shape == (l, 3) and rows.phi1.shape == (l,)
    assert np.all(rows.g >= 0) and np.all(rows.h > 0)
    res = ctrl.step(0.0, q0, v0)
    assert res.u.shape == (3,) and np.allclose(res.u, rows.u_ff + res.v)
    assert res.status == "optimal" and res.active.shape == (l,) and res.solve_time > 0


def test_cbf_rows_hold_at_optimal_steps(spec):
    """Whenever the status is optimal, the returned u satisfies every hard CBF row."""
    ctrl = gc.compile_spec(spec)
    rng = np.random.default_rng(0)
    q, v = states_in_C(ctrl, rng, 300)
    cs = ctrl.constraints
    n_opt = 0
    for k in range(len(q)):
        t = float(rng.uniform(0, 10))
        r = ctrl.step(t, q[k], v[k])
        rows = r.rows
        lhs = rows.phi0 @ r.u + rows.phi1 + cs.mu * rows.h**3
        if r.status == "optimal":
            n_opt += 1
            scale = np.maximum(np.linalg.norm(rows.phi0, axis=-1), 1e-12)
            assert np.all(lhs / scale >= -1e-6), (k, lhs)
            # the relaxed CLF row holds with the returned delta
            c_lhs = dot(rows.psi0, r.u) + rows.psi1 + ctrl.clf.eta * rows.V
            assert c_lhs <= r.delta + 1e-6 * max(1.0, abs(r.delta), np.linalg.norm(rows.psi0))
    assert n_opt > 250


@pytest.mark.parametrize("kind", ["geometric_pd", "clf_min_norm", "safety_filter"])
def test_closed_form_laws(spec, kind):
    ctrl = gc.compile_spec(spec, kind=kind)
    rng = np.random.default_rng(1)
    q, v = states_in_C(ctrl, rng, 100)
    for k in range(len(q)):
        r = ctrl.step(0.7, q[k], v[k])
        rows = r.rows
        v_pd = pd_feedback(ctrl.manifold, q[k], rows.e_q, rows.e_v, ctrl.kp, ctrl.kd)
        u_pd = rows.u_ff + v_pd
        # with input bounds, a law whose u leaves the box is clipped to it ("saturated")
        lo, hi = ctrl.bounds if ctrl.bounds is not None else (-np.inf, np.inf)
        inside = bool(np.all((u_pd >= lo) & (u_pd <= hi)))
        if kind == "geometric_pd":
            if inside:
                assert np.allclose(r.v, v_pd)
            else:
                assert r.status == "saturated" and np.allclose(r.u, np.clip(u_pd, lo, hi))
        elif kind == "clf_min_norm":
            if r.status == "saturated":
                assert np.all((r.u >= lo - 1e-12) & (r.u <= hi + 1e-12))
                continue
            c = dot(rows.psi0, rows.u_ff) + rows.psi1 + ctrl.clf.eta * rows.V
            # hard CLF: psi0.v + c <= 0 with equality when c > 0; v = 0 when c <= 0
            if c <= 0:
                assert np.allclose(r.v, 0.0)
            else:
                assert np.isclose(dot(rows.psi0, r.v) + c, 0.0, atol=1e-8 * (1 + abs(c)))
                # minimum H-norm: v is parallel to H^-1 psi0
                w = ctrl.H_inv @ rows.psi0
                assert np.allclose(np.cross(r.v, w), 0.0, atol=1e-9 * (1 + np.linalg.norm(r.v)))
        else:
            if r.status == "optimal" and not r.active.any() and inside:
                assert np.allclose(r.v, v_pd, atol=1e-7 * (1 + np.linalg.norm(v_pd)))


def test_backends_agree_on_real_states():
    """daqp and cvxpy give the same u on random states of every manifold, incl. hard cases."""
    rng = np.random.default_rng(5)
    n_checked = 0
    for path in BALL_SPECS:  # plants states on D through the ball centres
        spec = gc.load_spec(path)
        for fallback in ("zero", "least_violation"):
            fast = gc.compile_spec(
                spec.model_copy(update={"qp": spec.qp.model_copy(update={"fallback": fallback})})
            )
            ref = gc.compile_spec(fast.spec, backend="cvxpy")
            man = fast.manifold
            q = man.random_point(rng, 150, box=(np.full(3, -3.5), np.full(3, 3.5)))
            v = man.random_tangent(rng, q, 6.0)  # fast states: many infeasible ones
            # degenerate states: exactly at a constraint's singular set (phi0_i = 0)
            cs = fast.constraints
            qc = man.critical_points(cs.centers[0], rng.random((30, 3)))
            q = np.concatenate([q, qc])
            v = np.concatenate([v, man.random_tangent(rng, qc, 6.0)])
            statuses = set()
            for k in range(len(q)):
                t = float(rng.uniform(0, 10))
                a, b = fast.step(t, q[k], v[k]), ref.step(t, q[k], v[k])
                statuses.add(a.status)
                assert a.status == b.status, (path.stem, k, a.status, b.status)
                assert a.feasible == b.feasible
                scale = max(1.0, float(np.linalg.norm(a.u)))
                assert np.linalg.norm(a.u - b.u) / scale < 1e-6, (path.stem, k, a.u, b.u)
                n_checked += 1
            assert "optimal" in statuses
    assert n_checked > 1000


def test_planted_infeasible_state_falls_back():
    """At the centre of a keep-inside ball with |v|^2 > mu (gamma b)^3 the hard QP is infeasible."""
    spec = gc.load_spec(BALL_SPECS[0])
    assert BALL_SPECS[0].stem.startswith("paper_fig2")
    ctrl = gc.compile_spec(spec)
    man = ctrl.manifold
    cs = ctrl.constraints
    i = cs.names.index("outer_sphere")  # keep inside radius 3, centre 0
    # the inner sphere excludes the centre; drop it to plant the fault
    sub = gc.ConstraintSet(
        (cs.names[i],),
        cs.centers[i : i + 1],
        cs.b[i : i + 1],
        cs.sign[i : i + 1],
        cs.gamma[i : i + 1],
        cs.mu[i : i + 1],
    )
    for fallback in ("zero", "least_violation"):
        for backend in ("daqp", "cvxpy"):
            c = gc.Controller(
                man,
                sub,
                ctrl.clf,
                ctrl.reference,
                kind="clf_cbf_qp",
                fallback=fallback,
                backend=backend,
            )
            crit = (sub.mu[0] * (sub.gamma[0] * sub.b[0]) ** 3) ** 0.5
            v = np.array([crit * 1.1, 0.0, 0.0])
            r = c.step(0.0, cs.centers[i], v)
            assert r.status == "infeasible_fallback" and not r.feasible
            assert np.all(np.isfinite(r.u))
            if fallback == "zero":
                assert np.allclose(r.v, 0.0)
            # below the critical speed the same state is feasible
            r2 = c.step(0.0, cs.centers[i], v * 0.8)
            assert r2.status == "optimal" and r2.feasible


@pytest.mark.parametrize("bad", ["nan", "off", "shape"])
def test_bad_states_raise_typed_errors(spec, bad):
    ctrl = gc.compile_spec(spec)
    q = np.array(spec.initial.q, dtype=float)
    v = np.array(spec.initial.v, dtype=float)
    if bad == "nan":
        v[0] = np.nan
    elif bad == "off":
        q = q * 1.01
        if spec.system.manifold == "R3":  # every point of R3 is on the manifold: accepted
            assert np.all(np.isfinite(ctrl.step(0.0, q, v).u))
            return
    else:
        v = np.zeros(4)
    with pytest.raises(StateError):
        ctrl.step(0.0, q, v)
    with pytest.raises(StateError):
        ctrl.evaluate(0.0, q, v)


def test_build_objects_match_spec(spec):
    man = build_manifold(spec.system)
    cs = build_constraints(spec)
    clf = build_clf(spec)
    assert cs.size == len(spec.constraints)
    assert clf.c1(man.lambda_min) > 0
    for i, c in enumerate(spec.constraints):
        assert cs.sign[i] == (1.0 if c.keep == "inside" else -1.0)
        if cs.fixed_balls:
            assert cs.b[i] == pytest.approx(c.b)


@pytest.mark.parametrize(
    "bounds",
    [
        (np.ones(3),),
        (np.ones(3), np.zeros(3)),
        (np.zeros(2), np.ones(2)),
        (-np.ones(3), [1, 1, np.inf]),
    ],
    ids=["one", "crossed", "short", "inf"],
)
def test_controller_rejects_malformed_bounds(spec, bounds):
    ctrl = gc.compile_spec(spec)
    with pytest.raises(ValueError, match="u_min"):
        gc.Controller(ctrl.manifold, ctrl.constraints, ctrl.clf, ctrl.reference, bounds=bounds)
