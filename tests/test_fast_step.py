"""The compiled step (geocbf_spec.fast) against the reference numpy path, primitive by primitive.

The compiled kernels re-state the manifold primitives, the reference families, the generic rows
and the QP scaling/acceptance of the reference path; these tests pin each piece to its
reference on random states (on and off the manifold: RK4 stage points are off it), and the
whole step on states of real closed loops and random states of every spec, every QP kind, with
and without bounds. Agreement is to rounding (1e-10 relative), statuses and active sets exactly.
"""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest
from cases import BALL_SPECS

import geocbf_spec as gc
import geocbf_spec.controller as controller_module
import geocbf_spec.fast as fast_mod
from geocbf_spec.build import initial_state
from geocbf_spec.errors import StateError
from geocbf_spec.fast import fused, simloop
from geocbf_spec.fast import kernels as K
from geocbf_spec.manifolds import R3, S2, SO3
from geocbf_spec.reference import ReferenceTrajectory, make_reference
from geocbf_spec.rows import Rows
from geocbf_spec.tolerances import DEFAULT

# The paper's examples: the tests below plant states through ball centres and compare closed
# loops to 1e-9. The shape examples are compared step by step in tests/test_fast_shapes.py;
# their closed loops are not compared to 1e-9: drone_room's speed-limited phase amplifies a
# 1e-12 change of q0 to 8e-6 in q within 1 s on the numpy path alone (measured), so 1e-14
# per-step differences legitimately grow past 1e-9.
SPECS = BALL_SPECS
ROW_FIELDS = ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v", "psi")
RTOL = 1e-10

MANIFOLDS = {
    "R3": R3(2.0, gravity=(0.1, -0.3, -9.81)),
    "S2": S2(1.3, 0.7, gravity=9.81),
    "SO3": SO3(np.array([[0.9, 0.1, 0.05], [0.1, 1.2, -0.1], [0.05, -0.1, 1.6]]), (0.2, -0.4, 1.1)),
}


def _close(a, b, rtol=RTOL):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (a.shape, b.shape)
    scale = 1.0 + np.abs(b).max(initial=0.0)
    assert np.abs(a - b).max(initial=0.0) <= rtol * scale, (a, b)


def _pad(q):
    q = np.asarray(q, dtype=float).ravel()
    return tuple(np.concatenate([q, np.zeros(9 - q.size)]).tolist())


def _t3(x):
    return tuple(np.asarray(x, dtype=float).tolist())


def _mp(man):
    return fast_mod.manifold_params(man)


def _random_states(man, rng, n, off=0.0):
    q = man.random_point(rng, n, box=(np.full(3, -3.0), np.full(3, 3.0)))
    v = man.random_tangent(rng, q, 3.0)
    if off:  # RK4 stage points are O(dt^2) off the manifold: the formulas must still agree
        q = q + off * rng.standard_normal(q.shape)
        v = v + off * rng.standard_normal(v.shape)
    return q, v


@pytest.mark.parametrize("name", sorted(MANIFOLDS))
@pytest.mark.parametrize("off", [0.0, 1e-3])
def test_kernel_primitives_equal_the_manifold_primitives(name, off):
    man = MANIFOLDS[name]
    mc, mp = _mp(man)
    rng = np.random.default_rng(3)
    Q, Vq = _random_states(man, rng, 60, off)
    P, Vp = _random_states(man, rng, 60, off)
    Ap = rng.standard_normal((60, 3))
    for q, xi, p, xp, ap in zip(Q, Vq, P, Vp, Ap, strict=True):
        qq, pp = _pad(q), _pad(p)
        _close(K._psi(mc, mp, qq, pp), man.psi(q, p))
        _close(K._error(mc, mp, qq, pp), man.error(q, p))
        _close(K._error_rate(mc, mp, qq, _t3(xi), pp, _t3(xp)), man.error_rate(q, xi, p, xp))
        _close(K._transport(mc, mp, qq, pp, _t3(xp)), man.transport(q, p, xp))
        _close(
            K._transport_rate(mc, mp, qq, _t3(xi), pp, _t3(xp), _t3(ap)),
            man.transport_rate(q, xi, p, xp, ap),
        )
        _close(K._drift(mc, mp, qq, _t3(xi)), man.drift(q, xi))
        B, Bp, M, Mi = (np.reshape(x, (3, 3)) for x in K._input(mc, mp, qq))
        _close(B, man.input_matrix(q))
        _close(Bp, man.input_pinv(q))
        _close(M, man.M)
        _close(Mi, man.M_inv)
        _close(K._residual(mc, qq, _t3(xi)), man.residual(q, xi))


@pytest.mark.parametrize("name", sorted(MANIFOLDS))
def test_kernel_residual_is_inf_for_non_finite_states(name):
    man = MANIFOLDS[name]
    mc, _ = _mp(man)
    q, v = _random_states(man, np.random.default_rng(0), 1)
    for bad in (np.nan, np.inf, -np.inf):
        qb = q[0].copy()
        qb.flat[1] = bad
        assert K._residual(mc, _pad(qb), _t3(v[0])) == np.inf
        vb = v[0].copy()
        vb[2] = bad
        assert K._residual(mc, _pad(q[0]), _t3(vb)) == np.inf


def _sig(offset, rate=0.0, terms=()):
    return NS(
        offset=offset, rate=rate, terms=[NS(amplitude=a, frequency=w, phase=p) for a, w, p in terms]
    )


R0 = SO3(np.eye(3)).point_from_cube(np.array([[0.3, 0.7, 0.2]]))[0]
REFERENCES = {
    "constant_R3": (MANIFOLDS["R3"], NS(kind="constant", point=[1.0, -2.0, 0.5])),
    "constant_S2": (MANIFOLDS["S2"], NS(kind="constant", point=[0.0, 0.6, -0.8])),
    "constant_SO3": (MANIFOLDS["SO3"], NS(kind="constant", point=None, attitude=R0.tolist())),
    "sines": (
        MANIFOLDS["R3"],
        NS(
            kind="sines",
            x=_sig(0.5, 0.1, [(1.0, 2.0, 0.3), (0.2, 5.0, -1.0)]),
            y=_sig(-1.0, 0.0, [(0.7, 1.5, 0.0)]),
            z=_sig(0.0),
        ),
    ),
    "spherical": (
        MANIFOLDS["S2"],
        NS(
            kind="spherical",
            theta=_sig(1.0, 0.0, [(0.3, 1.1, 0.4)]),
            phi=_sig(0.2, 0.8, [(0.5, 0.7, -0.2)]),
            frame=R0.tolist(),
        ),
    ),
    "circle": (
        MANIFOLDS["S2"],
        NS(kind="circle", axis=[0.2, -0.3, 0.9], half_angle=0.6, phase=0.4, rate=1.3),
    ),
    "zyx": (
        MANIFOLDS["SO3"],
        NS(
            kind="zyx",
            yaw=_sig(0.3, 0.2, [(0.4, 1.0, 0.0)]),
            pitch=_sig(-0.2, 0.0, [(0.3, 2.0, 0.5)]),
            roll=_sig(0.1, -0.1, [(0.6, 0.5, 1.0)]),
            frame=R0.tolist(),
        ),
    ),
    "spin": (MANIFOLDS["SO3"], NS(kind="spin", attitude=R0.tolist(), omega=[0.3, -0.5, 1.2])),
    "spin_slow": (MANIFOLDS["SO3"], NS(kind="spin", attitude=None, omega=[1e-7, 0.0, 2e-7])),
}


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_kernel_reference_families_equal_reference_py(name):
    man, model = REFERENCES[name]
    ref = make_reference(model)
    mc, _ = _mp(man)
    rc, rp = fast_mod._reference_params(ref)
    assert rc != K.REF_GIVEN, "a built-in family must be compiled"
    given = np.zeros(15)
    for t in np.random.default_rng(1).uniform(-3.0, 40.0, 50):
        p, xi, a = K._reference(rc, rp, given, float(t), mc, DEFAULT.small_angle)
        r = ref(t)
        n = r.p.size
        _close(np.asarray(p)[:n], r.p.ravel())
        assert not any(np.asarray(p)[n:])
        _close(xi, r.xi)
        _close(a, r.a)


# ---------------------------------------------------------------------------------- whole step
def _pair(base, kind, bounds="spec", fallback=None, reference=None):
    kw = dict(
        kind=kind,
        kp=base.kp,
        kd=base.kd,
        H=base.H,
        lam=base.lam,
        bounds=base.bounds if bounds == "spec" else bounds,
        fallback=fallback or base.fallback,
    )
    ref = reference or base.reference
    fast = gc.Controller(base.manifold, base.constraints, base.clf, ref, **kw)
    slow = gc.Controller(base.manifold, base.constraints, base.clf, ref, compiled=False, **kw)
    assert fast._fast is not None and slow._fast is None
    return fast, slow


def _same_step(a, b):
    _close(a.u, b.u)
    _close(a.v, b.v)
    _close(a.delta, b.delta)
    assert a.status == b.status
    assert a.feasible == b.feasible
    assert np.array_equal(a.active, b.active)
    for f in ROW_FIELDS:
        x, y = getattr(a.rows, f), getattr(b.rows, f)
        assert np.shape(x) == np.shape(y), f
        _close(x, y)


def _states(base, n, seed):
    """Closed-loop states (realistic active sets) plus random states near them."""
    spec = base.spec
    q0, v0 = initial_state(spec)
    run = gc.simulate(base, t_final=1.5, dt=2e-3, q0=q0, v0=v0)
    idx = np.linspace(0, len(run.t) - 1, n // 2).astype(int)
    out = [(float(run.t[i]), run.q[i], run.v[i]) for i in idx]
    man = base.manifold
    rng = np.random.default_rng(seed)
    Q = man.retract(
        run.q[idx], man.tangent_project(run.q[idx], 0.3 * rng.standard_normal((len(idx), 3)))
    )
    Vv = man.tangent_project(Q, run.v[idx] + rng.standard_normal((len(idx), 3)))
    out += [(float(run.t[i]) + 0.37, Q[k], Vv[k]) for k, i in enumerate(idx)]
    return out


@pytest.fixture(scope="module", params=SPECS, ids=lambda p: p.stem)
def base(request):
    return gc.compile_spec(gc.load_spec(request.param))


@pytest.mark.parametrize("kind", gc.CONTROLLER_KINDS)
@pytest.mark.parametrize("bounds", ["spec", "tight", None])
def test_compiled_step_equals_reference_step(base, kind, bounds):
    if bounds == "tight":  # a box that is active at many states (and makes some infeasible)
        bounds = (np.full(3, -1.5), np.full(3, 1.5))
    fast, slow = _pair(base, kind, bounds)
    hits = 0
    for t, q, v in _states(base, 160, seed=hash(kind) % 1000):
        a, b = fast.step(t, q, v), slow.step(t, q, v)
        _same_step(a, b)
        hits += fast._fast.run(t, q, v, True, 0.0) is not None
        # RK4 stage points: unchecked, off the manifold
        qs = q + 1e-4 * np.ones_like(q)
        _same_step(fast.step(t, qs, v, check=False), slow.step(t, qs, v, check=False))
    # the compiled path is really taken (it declines only off verified optima)
    assert hits >= 0.5 * 160


def test_compiled_step_takes_no_shortcut_on_errors(base):
    fast, slow = _pair(base, "clf_cbf_qp")
    q0, v0 = initial_state(base.spec)
    q0, v0 = np.asarray(q0, float), np.asarray(v0, float)
    off = q0 * 1.01 if base.manifold.name != "R3" else q0
    bad_v = v0.copy()
    bad_v[0] = np.nan
    for q, v in ((off, v0), (q0, bad_v)):
        if base.manifold.name == "R3" and q is off:
            continue
        with pytest.raises(StateError) as e1:
            fast.step(0.0, q, v)
        with pytest.raises(StateError) as e2:
            slow.step(0.0, q, v)
        assert str(e1.value) == str(e2.value)
    # lists, float32 and non-contiguous arrays take the reference path or an equal one
    _same_step(fast.step(0.1, q0.tolist(), v0.tolist()), slow.step(0.1, q0, v0))
    _same_step(fast.step(0.1, q0.astype(np.float32), v0), slow.step(0.1, q0.astype(np.float32), v0))
    vv = np.stack([v0, v0], axis=-1)[:, 0]
    assert not vv.flags.c_contiguous
    _same_step(fast.step(0.1, q0, vv), slow.step(0.1, q0, v0))


def test_degenerate_rows_and_fallbacks_agree(base):
    """At a point of D (phi0_i = 0) and at infeasible states both paths give the same fallback."""
    man, cs = base.manifold, base.constraints
    rng = np.random.default_rng(7)
    for fb in ("zero", "least_violation"):
        fast, slow = _pair(base, "clf_cbf_qp", (np.full(3, -0.5), np.full(3, 0.5)), fallback=fb)
        statuses = set()
        for i in range(cs.size):
            Qd = man.critical_points(cs.centers[i][None], rng.random((4, 3)))
            for q in Qd:
                v = man.random_tangent(rng, q[None], 2.0)[0]
                a, b = fast.step(0.2, q, v), slow.step(0.2, q, v)
                _same_step(a, b)
                statuses.add(a.status)
        for t, q, v in _states(base, 40, seed=11):
            a, b = fast.step(t, q, 5.0 * v), slow.step(t, q, 5.0 * v)
            _same_step(a, b)
            statuses.add(a.status)
        assert statuses - {"optimal"}, "the planted states must exercise a fallback"


def test_user_reference_samples_are_passed_in(base):
    real = base.reference

    def fn(t):
        p, xi, a = real.fn(t)
        return p, 2.0 * xi, a

    custom = ReferenceTrajectory("custom", fn, True)
    fast, slow = _pair(base, "clf_cbf_qp", reference=custom)
    assert fast._fast.given
    for t, q, v in _states(base, 30, seed=5):
        _same_step(fast.step(t, q, v), slow.step(t, q, v))


def test_rows_built_by_the_fast_path_are_complete_rows(base):
    fast, _ = _pair(base, "clf_cbf_qp")
    q0, v0 = initial_state(base.spec)
    r = fast.step(0.0, np.asarray(q0, float), np.asarray(v0, float))
    assert r.status == "optimal"
    assert set(vars(r.rows)) == {f for f in ROW_FIELDS} == set(Rows.__dataclass_fields__)
    assert r.__match_args__ == ("u", "v", "delta", "status", "active", "solve_time",
                                "feasible", "rows")  # fmt: skip
    with pytest.raises(AttributeError):
        r.rows.V = 0.0  # still frozen
    with pytest.raises(AttributeError):
        r.u = r.u  # so is the result
    # a step's arrays are its own: the next step does not overwrite them
    u, g = r.u.copy(), r.rows.g.copy()
    fast.step(0.5, np.asarray(q0, float), -np.asarray(v0, float))
    assert np.array_equal(r.u, u) and np.array_equal(r.rows.g, g)


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_closed_loops_agree(path):
    """A well-resolved closed loop (the specs' dt) is the same through both paths."""
    spec = gc.load_spec(path)
    base = gc.compile_spec(spec)
    fast, slow = _pair(base, base.kind)
    q0, v0 = initial_state(spec)
    ra = gc.simulate(fast, t_final=1.0, dt=1e-3, q0=q0, v0=v0)
    rb = gc.simulate(slow, t_final=1.0, dt=1e-3, q0=q0, v0=v0)
    _close(ra.q, rb.q, 1e-9)
    _close(ra.u, rb.u, 1e-9)
    assert list(ra.status) == list(rb.status)


def test_only_supported_controllers_compile():
    spec = gc.load_spec(SPECS[0])
    base = gc.compile_spec(spec)
    assert base.with_kind("geometric_pd")._fast is not None  # closed forms: compiled too
    cv = gc.Controller(base.manifold, base.constraints, base.clf, base.reference, backend="cvxpy")
    assert cv._fast is None  # the reference backend solves through cvxpy
    assert cv.with_kind("clf_min_norm")._fast is not None  # no QP: the backend is irrelevant
    assert base.replace(compiled=False)._fast is None

    class MyR3(R3):
        pass

    mine = gc.Controller(MyR3(1.0), base.constraints, base.clf, base.reference)
    assert mine._fast is None  # a subclass may override a primitive the kernel cannot see


@pytest.mark.parametrize("kind", gc.CONTROLLER_KINDS)
def test_clean_closed_loops_never_leave_the_compiled_path(base, kind, monkeypatch):
    """On a closed loop every step is served compiled, but at points of D (there the reference
    path drops the degenerate row). The buffer is poisoned with NaN: nothing the kernel does not
    write may send a step to the slow path."""
    ctrl = base.replace(kind=kind)
    fs = ctrl._fast

    def poison(n):
        return np.full(n, np.nan)

    fs._alloc = poison  # the general compiled path's buffer
    monkeypatch.setattr(controller_module, "_empty", poison)  # the C path's (ctrl._lean)
    served, declined = [0], []
    real = fs.run

    def counting(t, q, v, check, t0):
        r = real(t, q, v, check, t0)
        if r is None:
            declined.append((t, q.copy(), v.copy()))
        else:
            served[0] += 1
        return r

    fs.run = counting
    lean = ctrl._lean  # the QP kinds on the C path: one compiled call (FastStep.c_step)
    assert (lean is None) == (kind in ("geometric_pd", "clf_min_norm"))
    if lean is not None:

        def counting_lean(t, q, v, out, check):
            code = lean(t, q, v, out, check)
            if code in (K.OK, fused.OK_INFEASIBLE, fused.HANDOFF):  # concluded
                served[0] += 1
            return code  # any other: the general path (``fs.run``) counts it

        object.__setattr__(ctrl, "_lean", counting_lean)  # white box: Controller is frozen
        object.__setattr__(ctrl, "_direct", None)  # the inlined c_step: through ``_lean``
    q0, v0 = initial_state(base.spec)
    simloop.ENABLED[0] = False  # the Python loop: every stage through ``step`` (the compiled
    try:  # loop's hand-backs: tests/test_sim_loop.py)
        gc.simulate(ctrl, t_final=0.3, dt=1e-3, q0=q0, v0=v0)
    finally:
        simloop.ENABLED[0] = True
    assert served[0] > 1000
    qp_rows = kind in ("clf_cbf_qp", "safety_filter")
    for t, q, v in declined:  # the initial attitude of so3_rigid_body_cones lies on D
        rows = ctrl.evaluate(t, ctrl.manifold.project(q, v)[0], v)
        assert qp_rows and np.linalg.norm(rows.phi0, axis=-1).min() < 1e-8, (t, q, v)


def test_compiled_acceleration_and_reference_sample_equal_numpy(base):
    """The simulator's a0 + B u and the memoised reference sample, compiled vs numpy."""
    fast, slow = _pair(base, "clf_cbf_qp")
    man = base.manifold
    rng = np.random.default_rng(2)
    for t, q, v in _states(base, 40, seed=3):
        u = 5.0 * rng.standard_normal(3)
        _close(fast.acceleration(q, v, u), man.drift(q, v) + man.input_matrix(q) @ u)
        assert np.array_equal(slow.acceleration(q, v, u), man.drift(q, v) + man.input_matrix(q) @ u)
        a, b = fast.reference_at(t + 0.1), slow.reference_at(t + 0.1)
        for x, y in ((a.p, b.p), (a.xi, b.xi), (a.a, b.a)):
            _close(x, y)
    # lists are accepted (the numpy fallback)
    q0, v0 = initial_state(base.spec)
    _close(
        fast.acceleration(q0, v0, [1.0, 2.0, 3.0]),
        slow.acceleration(np.asarray(q0, float), np.asarray(v0, float), np.array([1.0, 2.0, 3.0])),
    )


def _steps_with_answer(answer):
    """One step, compiled and on the numpy path, with the solver's ``(x, mu)`` rewritten."""
    base = gc.compile_spec(gc.load_spec(SPECS[1]))
    q0, v0 = (np.asarray(x, float) for x in initial_state(base.spec))
    results = []
    for compiled in (True, False):
        ctrl = base.replace(compiled=compiled)
        real = ctrl._qp._solve_qp

        def rewritten(real=real):
            x, mu, outcome, iters, msg = real()
            return (*answer(x, mu), outcome, iters, msg)

        ctrl._qp._solve_qp = rewritten
        results.append(ctrl.step(0.1, q0, v0))
    return results


@pytest.mark.parametrize(
    "answer",
    [
        lambda x, mu: (x[:2], mu),  # too short
        lambda x, mu: (np.append(x, 1.0), mu),  # too long
        lambda x, mu: (x, mu[:-1]),  # multipliers missing
        lambda x, mu: (x.astype(np.float32), mu),
        lambda x, mu: (x + 1e-3, mu),  # suboptimal
    ],
)
def test_broken_solver_answers_are_concluded_like_the_reference_path(answer):
    """A solver claiming 'optimal' with unusable or wrong arrays: the same flagged result."""
    a, b = _steps_with_answer(answer)
    assert a.status == b.status != "optimal"
    _close(a.u, b.u)


def test_a_solver_answer_as_a_list_is_checked_and_returned_as_arrays():
    out = _steps_with_answer(lambda x, mu: (list(x), list(mu)))
    for r in out:
        assert r.status == "optimal" and isinstance(r.v, np.ndarray) and r.v.shape == (3,)
    _same_step(*out)
