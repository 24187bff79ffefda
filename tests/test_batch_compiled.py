"""``step_batch`` on the compiled loop over states (``fast.simloop.step_many``).

Oracles: the numpy path of ``step_batch`` (``simloop.ENABLED[0] = False``: batched rows,
per-state backend solves) to rounding, and ``Controller.step`` itself, which the compiled batch
equals bit for bit (the same kernel at each state). States the compiled step does not conclude
(a point of D, non-finite data) take the numpy path inside the batch.
"""

from __future__ import annotations

import numpy as np
import pytest
from cases import EXAMPLE_SPECS

import geocbf_spec as gc
from geocbf_spec.batch import step_batch
from geocbf_spec.fast import simloop

KINDS = ("clf_cbf_qp", "clf_qp", "safety_filter", "geometric_pd", "clf_min_norm")
ROWS = ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v", "psi")
RTOL = 1e-9


def _numpy(ctrl, t, Q, V, **kw):
    simloop.ENABLED[0] = False
    try:
        return step_batch(ctrl, t, Q, V, **kw)
    finally:
        simloop.ENABLED[0] = True


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    ok = np.isfinite(b)
    assert (np.isfinite(a) == ok).all(), what
    scale = 1.0 + np.abs(b[ok]).max(initial=0.0)
    assert np.abs(a[ok] - b[ok]).max(initial=0.0) <= RTOL * scale, what


def _same(r, r0):
    for k in ("u", "v", "delta"):
        _close(getattr(r, k), getattr(r0, k), k)
    for k in ROWS:
        _close(getattr(r.rows, k), getattr(r0.rows, k), k)
    assert r.status.dtype == r0.status.dtype == object
    assert list(r.status) == list(r0.status)
    assert np.array_equal(r.active, r0.active) and np.array_equal(r.feasible, r0.feasible)
    assert np.array_equal(r.finite, r0.finite)


def _states(ctrl, n, seed):
    rng = np.random.default_rng(seed)
    man = ctrl.manifold
    Q = man.random_point(rng, n, box=(np.full(3, -4.0), np.full(3, 4.0)))
    V = man.random_tangent(rng, Q, 3.0)
    return rng.uniform(0.0, 5.0, n), Q, V


@pytest.fixture(scope="module", params=EXAMPLE_SPECS, ids=lambda p: p.stem)
def spec(request):
    return gc.load_spec(request.param)


@pytest.mark.parametrize("kind", KINDS)
def test_compiled_batch_equals_the_numpy_batch_and_step(spec, kind):
    ctrl = gc.compile_spec(spec, kind=kind)
    assert ctrl.compiled_loop() is not None
    T, Q, V = _states(ctrl, 120, seed=5)
    for t in (T, 1.7):
        r = step_batch(ctrl, t, Q, V)
        _same(r, _numpy(ctrl, t, Q, V))
        for i in range(0, len(V), 7):  # the same kernel as Controller.step: bit for bit
            s = ctrl.step(float(T[i]) if t is T else t, Q[i], V[i], check=False)
            assert np.array_equal(s.u, r.u[i]) and s.status == r.status[i]
            assert np.array_equal(s.active, r.active[i]) and s.delta == r.delta[i]
            assert np.array_equal(s.rows.phi0, r.rows.phi0[i])
    for fb in ("least_violation",) if ctrl.qp_backend is not None else ():
        c2 = ctrl.replace(fallback=fb, bounds=(np.full(3, -2.0), np.full(3, 2.0)))
        _same(step_batch(c2, T, Q, V), _numpy(c2, T, Q, V))


def test_states_the_compiled_step_declines_take_the_numpy_path():
    """A point of D (a ball's centre: a degenerate CBF row) and non-finite states in the
    middle of a batch: those states as the numpy path gives them."""
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "paper_fig2_point_mass.yaml")
    for kind in ("clf_cbf_qp", "geometric_pd"):
        ctrl = gc.compile_spec(spec, kind=kind)
        T, Q, V = _states(ctrl, 30, seed=2)
        Q[4] = ctrl.constraints.centers[0]
        V[9, 1] = np.nan
        Q[13, 0] = np.inf
        r, r0 = step_batch(ctrl, T, Q, V), _numpy(ctrl, T, Q, V)
        _same(r, r0)
        loop = ctrl.compiled_loop()
        codes = loop.step_many(T, Q.reshape(len(T), -1), V)[2]
        declined = {9, 13} | ({4} if ctrl.qp_backend is not None else set())
        assert set(np.flatnonzero(codes < 0).tolist()) == declined


def test_check_and_errors_are_unchanged():
    spec = gc.load_spec(EXAMPLE_SPECS[0].parent / "paper_fig3_spherical_pendulum.yaml")
    ctrl = gc.compile_spec(spec)
    T, Q, V = _states(ctrl, 5, seed=1)
    _same(step_batch(ctrl, T, Q, V, check=True), _numpy(ctrl, T, Q, V, check=True))
    Q[2] = 2.0 * Q[2]
    for f in (step_batch, _numpy):
        with pytest.raises(gc.StateError, match="2"):
            f(ctrl, T, Q, V, check=True)
    empty = step_batch(ctrl, 0.0, Q[:0], V[:0])
    assert empty.u.shape == (0, 3) and empty.status.shape == (0,)
