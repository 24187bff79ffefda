"""The compiled closed loop of ``simulate`` (geocbf_spec.fast.simloop) against the Python loop.

The Python loop (``simloop.ENABLED[0] = False``: the loop of ``simulate`` with the compiled step
at each stage, each stage a Python round trip) is the oracle. On R3 and S2 every operation of
the compiled loop is the Python loop's, in the same order, so the trajectories are equal bit for
bit (measured on every example spec and kind). On SO3 the flow update ``R @ hat(W)`` /
``R @ exp(hat(theta))`` is numpy's matmul in the Python loop (BLAS rounding) and a scalar
product here: they differ by an ulp per step, which stays below 1e-9 over the short runs below
(over 2 s, some SO3 closed loops amplify it exactly as much as they amplify the difference
between the compiled step and the numpy path: those runs are sensitive in themselves).
"""

from __future__ import annotations

import numpy as np
import pytest
from cases import EXAMPLE_SPECS

import geocbf_spec as gc
import geocbf_spec.fast as fast_mod
from geocbf_spec.build import initial_state
from geocbf_spec.fast import kernels as K
from geocbf_spec.fast import simloop
from geocbf_spec.manifolds import R3, S2, SO3
from geocbf_spec.reference import ReferenceTrajectory
from geocbf_spec.simulate import compiled_loop_for
from geocbf_spec.tolerances import DEFAULT

KINDS = ("clf_cbf_qp", "clf_qp", "safety_filter", "geometric_pd", "clf_min_norm")
FIELDS = ("t", "q", "v", "u", "V", "g", "h", "delta", "tracking_error", "q_ref")
SO3_TOL = 1e-9


def _pair(ctrl, **kw):
    """(compiled loop, Python loop) runs of ``simulate(ctrl, **kw)``."""
    assert ctrl.compiled_loop() is not None, ctrl.fast_reason
    r = gc.simulate(ctrl, **kw)
    simloop.ENABLED[0] = False
    try:
        assert ctrl.compiled_loop() is None
        r0 = gc.simulate(ctrl, **kw)
    finally:
        simloop.ENABLED[0] = True
    return r, r0


def _same(r, r0, exact):
    for k in FIELDS:
        a, b = getattr(r, k), getattr(r0, k)
        assert a.shape == b.shape and a.dtype == b.dtype, k
        if exact:
            assert np.array_equal(a, b), (k, np.abs(a - b).max())
        else:
            assert np.abs(a - b).max(initial=0.0) <= SO3_TOL, (k, np.abs(a - b).max())
    merr = np.abs(r.manifold_error - r0.manifold_error).max(initial=0.0)
    assert merr <= (1e-15 if exact else 1e-12), merr  # sqrt(x.x) here, BLAS norm there
    assert r.status.dtype == r0.status.dtype and (r.status == r0.status).all()
    assert r.events == r0.events
    assert r.stop_reason == r0.stop_reason
    assert r.solve_time.shape == r0.solve_time.shape and (r.solve_time > 0).all()


@pytest.fixture(scope="module", params=EXAMPLE_SPECS, ids=lambda p: p.stem)
def spec(request):
    return gc.load_spec(request.param)


@pytest.mark.parametrize("kind", KINDS)
def test_compiled_loop_equals_the_python_loop(spec, kind):
    """Every example spec and kind: continuous loop, zero-order hold, every K-th record."""
    ctrl = gc.compile_spec(spec, kind=kind)
    q0, v0 = initial_state(spec)
    exact = not isinstance(ctrl.manifold, SO3)
    for kw in ({}, {"control_period": 5e-3}, {"record_every": 7}):
        r, r0 = _pair(ctrl, t_final=0.5, dt=2e-3, q0=q0, v0=v0, **kw)
        _same(r, r0, exact)


def test_compiled_loop_both_fallbacks_and_rkmk4(spec):
    ctrl = gc.compile_spec(spec)
    q0, v0 = initial_state(spec)
    exact = not isinstance(ctrl.manifold, SO3)
    _same(*_pair(ctrl.replace(fallback="least_violation"), t_final=0.5, dt=2e-3, q0=q0, v0=v0),
          exact)  # fmt: skip
    if isinstance(ctrl.manifold, SO3):
        man = ctrl.manifold
        lie = ctrl.replace(manifold=SO3(man.J, man.mgrho, lie_group_flow=not man.lie_group_flow))
        _same(*_pair(lie, t_final=0.5, dt=2e-3, q0=q0, v0=v0), False)


def test_statuses_and_events_of_a_busy_run():
    """Saturation, infeasible steps, status changes and violations: the same events."""
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "spacecraft_sun_avoidance.yaml")
    ctrl = gc.compile_spec(spec, kind="clf_min_norm")
    q0, v0 = initial_state(spec)
    r, r0 = _pair(ctrl, t_final=2.0, dt=2e-3, q0=q0, v0=v0)
    assert {"saturated", "infeasible_fallback"} <= set(r0.status.tolist())
    assert len(r0.events) >= 5
    _same(r, r0, False)


def test_progress_calls_are_unchanged():
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "paper_fig3_spherical_pendulum.yaml")
    ctrl = gc.compile_spec(spec)
    for n in (7, 250, 1001):
        calls: list[list[float]] = [[], []]
        kw = {"t_final": n * 1e-3, "dt": 1e-3}
        r = gc.simulate(ctrl, progress=calls[0].append, **kw)
        simloop.ENABLED[0] = False
        try:
            r0 = gc.simulate(ctrl, progress=calls[1].append, **kw)
        finally:
            simloop.ENABLED[0] = True
        assert calls[0] == calls[1] and len(calls[0]) >= min(n, 100)
        _same(r, r0, True)


def test_a_step_the_compiled_step_declines_runs_on_the_python_path():
    """Start at the centre of a keep-out ball (a point of D: a degenerate CBF row): the
    compiled step declines, that step runs on the Python loop, the next ones compiled."""
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "paper_fig2_point_mass.yaml")
    ctrl = gc.compile_spec(spec)
    c = np.asarray(ctrl.constraints.centers[0], dtype=float)
    v0 = np.array([0.3, -0.2, 0.1])
    loop = ctrl.compiled_loop()
    x, y = np.zeros(9), np.zeros(3)
    x[:3], y[:] = c, v0
    st = np.zeros(simloop.ST_SIZE, dtype=np.int64)
    viol = np.zeros(ctrl.constraints.size, dtype=bool)
    k, rec, _, _, code = loop.run(0, 10, 10, 1e-3, 0, 1, (1e-3, 1e6), x, y, np.zeros(3), st, viol)
    assert (k, code, len(rec["t"])) == (0, simloop.HAND_BACK, 0)  # nothing of step 0 kept
    assert np.array_equal(x[:3], c) and np.array_equal(y, v0)  # the state is untouched
    r, r0 = _pair(ctrl, t_final=0.2, dt=1e-3, q0=c, v0=v0)
    _same(r, r0, True)


def test_a_diverging_run_stops_with_the_python_loop_message():
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "paper_fig3_spherical_pendulum.yaml")
    ctrl = gc.compile_spec(spec, kind="geometric_pd").replace(kp=4e7, kd=1e5)
    q0, v0 = initial_state(spec)
    r, r0 = _pair(ctrl, t_final=1.0, dt=1e-2, q0=q0, v0=v0)
    assert r0.stop_reason.startswith("diverged"), r0.stop_reason
    _same(r, r0, True)
    r, r0 = _pair(ctrl, t_final=1.0, dt=1e-2, q0=q0, v0=np.cross(q0, [2e6, 0, 0]))
    assert r0.stop_reason.startswith("diverged: speed") and len(r0.t) == 1
    _same(r, r0, True)


def test_where_the_compiled_loop_does_not_apply():
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "paper_fig3_spherical_pendulum.yaml")
    ctrl = gc.compile_spec(spec)
    assert ctrl.compiled_loop() is not None
    assert ctrl.replace(compiled=False).compiled_loop() is None
    ref = ctrl.reference
    given = ctrl.replace(reference=ReferenceTrajectory(ref.kind, ref.fn, ref.time_varying))
    assert given.compiled_loop() is None  # a user-made reference is sampled in Python
    old = fast_mod.C_PATH[0]
    fast_mod.C_PATH[0] = False
    try:  # a QP kind off DAQP's C path
        assert ctrl.replace(kp=ctrl.kp).compiled_loop() is None
    finally:
        fast_mod.C_PATH[0] = old

    class Logged(gc.Controller):
        def step(self, t, q, v, *, check=True):  # type: ignore[no-untyped-def]
            return super().step(t, q, v, check=check)

    sub = Logged(**ctrl.config())
    assert sub.compiled_loop() is not None  # but simulate does not use it: step is overridden
    assert compiled_loop_for(sub, False) is None and compiled_loop_for(ctrl, True) is None
    assert compiled_loop_for(ctrl, False) is not None
    kw = {"t_final": 0.05, "dt": 1e-3}
    _same(gc.simulate(sub, **kw), _pair(ctrl, **kw)[1], True)


@pytest.mark.parametrize("name", ["R3", "S2", "SO3", "SO3-lie"])
@pytest.mark.parametrize("off", [0.0, 1e-3])
def test_flow_kernels_equal_the_manifold_flow(name, off):
    """``kernels.from_flow``, ``flow``, ``flow_update``, ``flow_dexpinv``,
    ``flow_residual`` against the manifold's numpy methods, on and off the manifold."""
    J = np.array([[0.9, 0.1, 0.05], [0.1, 1.2, -0.1], [0.05, -0.1, 1.6]])
    man = {
        "R3": R3(2.0, gravity=(0.1, -0.3, -9.81)),
        "S2": S2(1.3, 0.7, gravity=9.81),
        "SO3": SO3(J, (0.2, -0.4, 1.1)),
        "SO3-lie": SO3(J, (0.2, -0.4, 1.1), lie_group_flow=True),
    }[name]
    mc, mp = fast_mod.manifold_params(man)
    lie = K.lie_flow(mc, mp)
    assert lie == (name == "SO3-lie")
    rng = np.random.default_rng(11)
    Q = man.random_point(rng, 40, box=(np.full(3, -3.0), np.full(3, 3.0)))
    V = man.random_tangent(rng, Q, 3.0)
    for q, v in zip(Q, V, strict=True):
        x, y = man.to_flow(q, v)
        x = x + off * rng.standard_normal(x.shape)
        y = y + off * rng.standard_normal(y.shape)
        xt, yt = _pad(x), tuple(y.tolist())
        a = rng.standard_normal(3)
        qq, vv = man.from_flow(x, y)
        kq, kv = K.from_flow(mc, xt, yt)
        np.testing.assert_allclose(np.array(kq)[: x.size], qq.ravel(), rtol=0, atol=1e-15)
        np.testing.assert_allclose(kv, vv, rtol=0, atol=1e-15)
        dx, dy = man.flow(x, y, a)
        kdx, kdy = K.flow(mc, lie, xt, yt, tuple(a.tolist()))
        np.testing.assert_allclose(np.array(kdx)[: dx.size], dx.ravel(), atol=1e-14, rtol=0)
        np.testing.assert_allclose(kdy, dy, atol=1e-14, rtol=0)
        th = 1e-2 * dx
        up = man.flow_update(x, th)
        kup = K.flow_update(lie, xt, _pad(th), DEFAULT.small_angle)
        np.testing.assert_allclose(np.array(kup)[: up.size], up.ravel(), atol=1e-14, rtol=0)
        k = rng.standard_normal(dx.shape)
        di = man.flow_dexpinv(th, k)
        kdi = K.flow_dexpinv(lie, _pad(th), _pad(k))
        np.testing.assert_allclose(np.array(kdi)[: di.size], di.ravel(), atol=1e-14, rtol=0)
        res = float(man.flow_residual(x, y))
        assert abs(K.flow_residual(mc, xt, yt) - res) <= 1e-14


def _pad(x):
    x = np.asarray(x, dtype=float).ravel()
    return tuple(np.concatenate([x, np.zeros(9 - x.size)]).tolist())


@pytest.mark.parametrize("kind", KINDS)
def test_clean_closed_loops_stay_in_the_compiled_loop(spec, kind):
    """Every step of a clean closed loop runs compiled, but at points of D (a degenerate CBF
    row: the initial attitude of so3_rigid_body_cones) -- as the compiled step itself does
    (tests/test_fast_step.py)."""
    ctrl = gc.compile_spec(spec, kind=kind)
    loop = ctrl.compiled_loop()
    real, back = loop.run, []

    def counting(k0, *args):  # type: ignore[no-untyped-def]
        out = real(k0, *args)
        if out[-1] == simloop.HAND_BACK:
            back.append(out[0])
        return out

    loop.run = counting
    q0, v0 = initial_state(spec)
    try:
        r = gc.simulate(ctrl, t_final=0.3, dt=1e-3, q0=q0, v0=v0)
    finally:
        del loop.run
    assert r.stop_reason == "completed" and len(r.t) == 301
    for k in back:
        rows = ctrl.evaluate(r.t[k], ctrl.manifold.project(r.q[k], r.v[k])[0], r.v[k])
        assert kind in ("clf_cbf_qp", "safety_filter"), (k, r.t[k])
        assert np.linalg.norm(rows.phi0, axis=-1).min() < 1e-8, (k, r.t[k])


def test_numba_disable_jit_runs_the_same_source_in_plain_python():
    """NUMBA_DISABLE_JIT=1: the kernels and the closed loop run as Python (the C path is off,
    said in one line: its call is an intrinsic); the results equal the compiled ones."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    code = (
        "import json, geocbf_spec as gc\n"
        "from geocbf_spec.fast import cdaqp\n"
        "spec = gc.load_spec('specs/paper_fig3_spherical_pendulum.yaml')\n"
        "out = {'line': cdaqp.status_line()}\n"
        "for kind in ('clf_cbf_qp', 'geometric_pd'):\n"
        "    c = gc.compile_spec(spec, kind=kind)\n"
        "    r = gc.simulate(c, t_final=0.02, dt=2e-3)\n"
        "    out[kind] = [r.q.tolist(), r.status.tolist(), c.compiled_loop() is not None]\n"
        "print(json.dumps(out))\n"
    )
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": str(root)}
    res = subprocess.run(
        [sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert "the C path is off: numba's JIT is disabled" in got["line"]
    spec = gc.load_spec(root / "specs" / "paper_fig3_spherical_pendulum.yaml")
    for kind, loop in (("clf_cbf_qp", False), ("geometric_pd", True)):
        r = gc.simulate(gc.compile_spec(spec, kind=kind), t_final=0.02, dt=2e-3)
        q, status, has_loop = got[kind]
        assert has_loop is loop  # a QP kind needs the C path; the closed forms run the loop
        assert status == r.status.tolist()
        assert np.abs(np.array(q) - r.q).max() <= 1e-12
