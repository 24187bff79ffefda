"""The compiled rows batch (``fast.rows_batch.rows_many``) against the numpy oracle.

``batch.evaluate_batch`` and ``Controller.evaluate`` compute the rows in one compiled call (the
kernel of ``step`` in its rows-only mode). The oracle is :func:`geocbf_spec.rows.evaluate_rows`
with the numpy reference. Checked here:

* every example spec and every shape on each of its manifolds, with a time per state (moving
  constraints and references), points of D, off-manifold and non-finite states: the rows
  agree to 1e-12 relative (each entry scaled by ``max(1, |x|)``);
* exactly the non-finite states take the numpy fallback, and there the rows are numpy's, bit
  for bit (NaN and inf where numpy has them);
* a controller whose ``reference_at`` is replaced, one with ``compiled=False`` and a product
  keep numpy;
* ``Controller.evaluate`` validates and raises exactly as before;
* under ``NUMBA_DISABLE_JIT=1`` the same source runs as Python and gives the same rows.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cases import EXAMPLE_SPECS, make_manifold, random_clf, random_reference
from test_fast_shapes import FACTORIES, ON, _seed, _set

import geocbf_spec as gc
from geocbf_spec import batch
from geocbf_spec.batch import evaluate_batch
from geocbf_spec.fast import kernels as K
from geocbf_spec.fast import rows_batch
from geocbf_spec.products import build_product
from geocbf_spec.reference import ReferenceTrajectory
from geocbf_spec.rows import evaluate_rows
from geocbf_spec.verify.context import VerifyContext

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v", "psi")
RTOL = 1e-12


def _close(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    err = np.abs(a - b) / np.maximum(1.0, np.abs(b))
    assert (err <= RTOL).all(), (what, float(err.max()))


def _oracle(ctrl, T, Q, V):
    """``evaluate_rows`` at ``(T[i], Q[i], V[i])`` with the numpy reference."""
    with np.errstate(all="ignore"):
        return evaluate_rows(ctrl.manifold, ctrl.constraints, ctrl.clf, Q, V, ctrl.reference(T), T)


def _states(ctrl, n, seed):
    """``n`` random states and times, then points of D of every block (at their states'
    times), off-manifold states and non-finite ones; the indices of the non-finite ones."""
    rng = np.random.default_rng(seed)
    man = ctrl.manifold
    Q = man.random_point(rng, n, box=(np.full(3, -3.0), np.full(3, 3.0)))
    V = man.random_tangent(rng, Q, 3.0)
    V[::5] *= 0.05
    T = rng.uniform(0.0, 6.0, n)
    qs, vs, ts = [Q], [V], [T]
    for blk in ctrl.constraints.blocks:
        for comp in blk.shape.singular_components(man):
            t = rng.uniform(0.0, 6.0, 3)
            q = np.asarray(comp.sample(rng.random((3, comp.cube_dim)), t), dtype=float)
            v = np.zeros((3, 3)) if comp.velocity_zero else man.random_tangent(rng, q, 1.0)
            qs.append(q)
            vs.append(v)
            ts.append(t)
    q_off = Q[:4] * 1.01 + 0.003  # off the manifold (the unchecked RK4 stage points)
    qs.append(q_off)
    vs.append(V[:4] + 0.01)
    ts.append(T[:4])
    Q, V, T = np.concatenate(qs), np.concatenate(vs), np.concatenate(ts)
    m = len(V)
    bad = np.array([m - 1, m - 3, 2, 7])
    V[m - 1, 1] = np.nan
    Q.reshape(m, -1)[m - 3, 0] = np.inf
    V[2, 0] = np.inf
    Q.reshape(m, -1)[7, -1] = np.nan
    return T, Q, V, np.sort(bad)


def _step_kernel_rows(rb, t, Q, V, idx):
    """The rows of the states ``idx`` by ``kernels.step_kernel`` itself, called state by state
    with the batch's packed arrays (its manifold code read at run time, the step's path)."""
    N = len(V)
    T = np.broadcast_to(np.asarray(t, dtype=float), (N,))
    G = rb._samples(np.array(T), np.ndim(t) == 0)
    Qf = np.ascontiguousarray(Q, dtype=float).reshape(N, -1)
    ip, mp, rp, sc, spar, cpar, gp, A, b, f = rb.args
    l, n, o = rb.l, rb.input_dim, K.OUT_G
    rows = {name: [] for name in FIELDS}
    out = np.empty(rb.nout)
    for i in idx:
        given = G[0] if G.shape[0] == 1 else G[i]
        code = K.step_kernel(T[i], Qf[i], np.ascontiguousarray(V[i], dtype=float), out, ip,
                             mp, rp, given, sc, spar, cpar, gp, A, b, f)  # fmt: skip
        assert code == K.OK
        got = {
            "V": out[K.OUT_V], "psi": out[K.OUT_PSI], "psi1": out[K.OUT_PSI1],
            "psi0": out[K.OUT_PSI0 : K.OUT_PSI0 + n], "u_ff": out[K.OUT_UFF : K.OUT_UFF + n],
            "e_q": out[K.OUT_EQ : K.OUT_EQ + n], "e_v": out[K.OUT_EV : K.OUT_EV + n],
            "g": out[o : o + l], "h": out[o + l : o + 2 * l], "phi1": out[o + 2 * l : o + 3 * l],
            "phi0": out[o + 3 * l : o + (3 + n) * l].reshape(l, n),
        }  # fmt: skip
        for name in FIELDS:
            rows[name].append(np.array(got[name]))
    return {name: np.array(a).reshape(len(idx), *np.shape(a)[1:]) for name, a in rows.items()}


def _check_batch(ctrl, T, Q, V, bad):
    rb = rows_batch.for_controller(ctrl)
    assert rb is not None
    fields, codes = rb.run(T, Q, V)
    assert np.flatnonzero(codes).tolist() == bad.tolist()  # points of D are concluded
    good = np.setdiff1d(np.arange(len(V)), bad)
    for t in (T, 1.7):
        r = evaluate_batch(ctrl, t, Q, V)
        if t is T:  # the compiled loop served the other states (its own bits)
            for f, a in fields.items():
                np.testing.assert_array_equal(getattr(r, f)[good], a[good], err_msg=f)
        # bit for bit the rows of the step's own kernel (the batch's loops are specialised
        # per manifold, and one time shares its reference sample: neither changes a bit)
        step = _step_kernel_rows(rb, t, Q, V, good)
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(r, f)[good], step[f], err_msg=f)
        tt = T if t is T else np.full(len(V), t)
        ref = _oracle(ctrl, tt[good], Q[good], V[good])
        for f in FIELDS:
            _close(getattr(r, f)[good], getattr(ref, f), f)
        # the fallback: numpy's own rows at those states (bit for bit, NaN where numpy has it)
        tb = T[bad] if t is T else t
        rf = ctrl.reference(tb) if t is T else ctrl.reference_at(t)
        with np.errstate(all="ignore"):
            fb = evaluate_rows(ctrl.manifold, ctrl.constraints, ctrl.clf, Q[bad], V[bad], rf, tb)
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(r, f)[bad], getattr(fb, f), err_msg=f)
            assert getattr(r, f).shape == (len(V), *np.shape(getattr(fb, f))[1:])


@pytest.fixture(scope="module", params=EXAMPLE_SPECS, ids=lambda p: p.stem)
def spec(request):
    return gc.load_spec(request.param)


def test_every_example_spec_rows_equal_the_oracle(spec):
    ctrl = gc.compile_spec(spec)
    T, Q, V, bad = _states(ctrl, 300, seed=3)
    _check_batch(ctrl, T, Q, V, bad)
    # Controller.evaluate (one state): the compiled rows, numpy's shapes and types
    slow = ctrl.replace(compiled=False)
    for i in range(0, 300, 29):
        a, b = ctrl.evaluate(T[i], Q[i], V[i]), slow.evaluate(T[i], Q[i], V[i])
        c = rows_batch.for_controller(ctrl).rows_one(float(T[i]), Q[i], V[i])
        for f in FIELDS:
            assert np.array_equal(getattr(a, f), getattr(c, f)), f  # the compiled rows
            x, y = getattr(a, f), getattr(b, f)
            assert type(x) is type(y) and np.shape(x) == np.shape(y), f
            _close(x, y, f)


CASES = [(m, s) for m in ON for s in ON[m]]


@pytest.mark.parametrize(("mname", "shape"), CASES, ids=[f"{m}-{s}" for m, s in CASES])
def test_every_shape_rows_equal_the_oracle(mname, shape):
    rng = np.random.default_rng(_seed(mname, shape))
    man = make_manifold(mname)
    f = FACTORIES[shape]
    cs = _set(man, [f(man, rng, 3), FACTORIES["speed"](man, rng, 1)], rng)
    ctrl = gc.Controller(man, cs, random_clf(rng), random_reference(mname, rng))
    assert ctrl.fast_reason is None
    T, Q, V, bad = _states(ctrl, 200, seed=_seed(shape, mname))
    _check_batch(ctrl, T, Q, V, bad)


@pytest.mark.parametrize("form", ["blocks", "balls"])
def test_no_constraints_and_empty_batches(form):
    """No constraint: no block at all, or the ball form with no centres (an empty Ball block;
    its kernel parameters once failed with a bare ValueError from ``reshape(0, -1)``)."""
    man = make_manifold("S2")
    rng = np.random.default_rng(1)
    if form == "blocks":
        cs = gc.ConstraintSet((), sign=[], gamma=[], mu=[], blocks=())
    else:
        cs = gc.ConstraintSet((), centers=np.zeros((0, 3)), b=[], sign=[], gamma=[], mu=[])
        assert [blk.shape.size for blk in cs.blocks] == [0]
    ctrl = gc.Controller(man, cs, random_clf(rng), random_reference("S2", rng))
    assert ctrl.fast_reason is None  # the compiled step takes the empty block
    T, Q, V, bad = _states(ctrl, 40, seed=2)
    _check_batch(ctrl, T, Q, V, bad)
    r = evaluate_batch(ctrl, 0.0, Q[:0], V[:0])
    assert r.g.shape == (0, 0) and r.phi0.shape == (0, 0, 3) and r.V.shape == (0,)


def test_user_made_reference_is_sampled_in_numpy():
    """A reference with no compiled family (sampled by numpy, passed in per state)."""
    spec = gc.load_spec(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    base = gc.compile_spec(spec)
    mine = ReferenceTrajectory("user", base.reference.fn, True)  # no family: numpy samples it
    ctrl = base.replace(reference=mine)
    rb = rows_batch.for_controller(ctrl)
    assert rb is not None and rb.given
    T, Q, V, bad = _states(ctrl, 60, seed=4)
    _check_batch(ctrl, T, Q, V, bad)


class _Shifted(gc.Controller):
    """A subclass whose reference sample is shifted by one second."""

    def reference_at(self, t):
        return self.reference(t + 1.0)


def test_a_replaced_reference_sample_keeps_numpy(monkeypatch):
    spec = gc.load_spec(ROOT / "specs" / "paper_fig2_point_mass.yaml")
    ctrl = gc.compile_spec(spec)
    sub = _Shifted(**ctrl.config())
    _, Q, V, _ = _states(ctrl, 20, seed=5)
    Q, V = Q[10:20], V[10:20]  # finite states
    assert batch._compiled_rows(sub) is None and batch._compiled_rows(ctrl) is not None
    r = evaluate_batch(sub, 0.5, Q, V)
    want = evaluate_rows(sub.manifold, sub.constraints, sub.clf, Q, V, ctrl.reference(1.5), 0.5)
    np.testing.assert_array_equal(r.V, want.V)
    one = sub.evaluate(0.5, Q[0], V[0])
    assert one.V == evaluate_rows(sub.manifold, sub.constraints, sub.clf, Q[0], V[0],
                                  ctrl.reference(1.5), 0.5).V  # fmt: skip
    # a patch of the class itself: numpy too (the shipped piece is captured at import)
    monkeypatch.setattr(gc.Controller, "reference_at", _Shifted.reference_at)
    assert batch._compiled_rows(ctrl) is None
    np.testing.assert_array_equal(evaluate_batch(ctrl, 0.5, Q, V).V, want.V)
    assert ctrl.evaluate(0.5, Q[0], V[0]).V == one.V


def test_a_patched_numpy_rows_function_is_what_evaluate_uses(monkeypatch):
    """A test double of the numpy rows (``controller.evaluate_rows``, ``batch.evaluate_rows``):
    ``ctrl.evaluate`` and ``evaluate_batch`` call it, as they did before the compiled rows."""
    import geocbf_spec.controller as controller_mod

    spec = gc.load_spec(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    ctrl = gc.compile_spec(spec)
    q, v = np.array([0.0, 0.6, 0.8]), np.array([0.1, 0.0, 0.0])
    real = evaluate_rows

    def flipped(*a, **k):
        r = real(*a, **k)
        return gc.Rows(**{**r.__dict__, "phi1": -r.phi1})

    want = -ctrl.evaluate(0.2, q, v).phi1
    monkeypatch.setattr(controller_mod, "evaluate_rows", flipped)
    _close(ctrl.evaluate(0.2, q, v).phi1, want, "phi1")
    monkeypatch.setattr(batch, "evaluate_rows", flipped)
    _close(evaluate_batch(ctrl, 0.2, q[None], v[None]).phi1[0], want, "phi1")


def test_without_the_compiled_step_numpy_rows():
    spec = gc.load_spec(ROOT / "specs" / "drone_room.yaml")
    ctrl = gc.compile_spec(spec).replace(compiled=False)
    assert rows_batch.for_controller(ctrl) is None
    T, Q, V, bad = _states(ctrl, 30, seed=6)
    good = np.setdiff1d(np.arange(len(V)), bad)
    T, Q, V = T[good], Q[good], V[good]
    r = evaluate_batch(ctrl, T, Q, V)
    want = _oracle(ctrl, T, Q, V)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(r, f), getattr(want, f))


def test_a_product_takes_numpy():
    path = sorted((ROOT / "specs" / "products").glob("*.yaml"))[0]
    ctrl, q0, v0 = build_product(gc.load_any_spec(path))
    assert ctrl.fast_reason is None  # the compiled product step: its rows stay numpy here
    assert rows_batch.for_controller(ctrl) is None
    parts = (ctrl.manifold, ctrl.constraints, ctrl.clf, ctrl.reference)
    assert rows_batch.RowsBatch.build(*parts) is None
    with pytest.raises(gc.UsageError, match=r"RowsBatch\.build"):
        rows_batch.RowsBatch(*parts, None)
    Q, V = np.stack([q0, q0]), np.stack([v0, v0])
    r = evaluate_batch(ctrl, 0.0, Q, V)
    np.testing.assert_array_equal(r.g[1], ctrl.evaluate(0.0, q0, v0).g)


def test_validation_and_errors_are_unchanged():
    spec = gc.load_spec(ROOT / "specs" / "paper_fig3_spherical_pendulum.yaml")
    ctrl = gc.compile_spec(spec)
    slow = ctrl.replace(compiled=False)
    q, v = np.array([0.0, 0.6, 0.8]), np.array([0.1, 0.0, 0.0])
    bad = [
        (0.0, 2.0 * q, v),  # off the sphere
        (0.0, q, np.array([np.nan, 0.0, 0.0])),
        (np.nan, q, v),
        (0.0, q[:2], v),
        (0.0, "q", v),
    ]
    for t, qq, vv in bad:
        msgs = []
        for c in (ctrl, slow):
            with pytest.raises(gc.GeocbfError) as e:
                c.evaluate(t, qq, vv)
            msgs.append((type(e.value), str(e.value)))
        assert msgs[0] == msgs[1]
    _, Q, V, _ = _states(ctrl, 20, seed=1)
    Q, V = Q[10:16], V[10:16]  # finite states
    Q[3] = 2.0 * Q[3]
    with pytest.raises(gc.StateError, match=r"states\[3\]"):
        evaluate_batch(ctrl, 0.0, Q, V, check=True)
    with pytest.raises(gc.StateError, match="evaluate_batch: t"):
        evaluate_batch(ctrl, np.zeros(2), Q, V)
    with pytest.raises(gc.StateError, match="states: V"):
        evaluate_batch(ctrl, 0.0, Q, V[:, :2])
    assert gc.evaluate_batch is evaluate_batch


_SCRIPT = """
import json, sys
import numpy as np
import geocbf_spec as gc
from geocbf_spec.fast import rows_batch
FIELDS = ("V", "psi0", "psi1", "u_ff", "g", "h", "phi0", "phi1", "e_q", "e_v", "psi")
out = {"jit": rows_batch.JIT}
for name in sys.argv[1:]:
    ctrl = gc.compile_spec(gc.load_spec(name))
    rng = np.random.default_rng(11)
    Q = ctrl.manifold.random_point(rng, 25, box=(np.full(3, -3.0), np.full(3, 3.0)))
    V = ctrl.manifold.random_tangent(rng, Q, 2.0)
    T = rng.uniform(0.0, 5.0, 25)
    r = gc.evaluate_batch(ctrl, T, Q, V)
    out[name] = {f: np.asarray(getattr(r, f)).tolist() for f in FIELDS}
    out[name]["codes"] = rows_batch.for_controller(ctrl).run(T, Q, V)[1].tolist()
print(json.dumps(out))
"""


def test_numba_disable_jit_runs_the_same_source():
    which = ("paper_fig3_spherical_pendulum.yaml", "drone_room.yaml", "so3_rigid_body_cones.yaml")
    names = [str(ROOT / "specs" / n) for n in which]
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    res = subprocess.run([sys.executable, "-c", _SCRIPT, *names], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=600, check=True)  # fmt: skip
    got = json.loads(res.stdout)
    assert got["jit"] is False
    for name in names:
        ctrl = gc.compile_spec(gc.load_spec(name))
        rng = np.random.default_rng(11)
        Q = ctrl.manifold.random_point(rng, 25, box=(np.full(3, -3.0), np.full(3, 3.0)))
        V = ctrl.manifold.random_tangent(rng, Q, 2.0)
        T = rng.uniform(0.0, 5.0, 25)
        r = evaluate_batch(ctrl, T, Q, V)
        assert got[name]["codes"] == [0] * 25
        for f in FIELDS:
            _close(np.array(got[name][f]), getattr(r, f), f)


@pytest.mark.parametrize(
    "name", ["paper_fig3_spherical_pendulum", "drone_room", "spacecraft_sun_avoidance"]
)
def test_verify_context_rows_numpy_by_default_compiled_on_request(name):
    ctx = VerifyContext(gc.load_spec(ROOT / "specs" / f"{name}.yaml"), 0)
    assert ctx.compiled_rows is not None
    rng = np.random.default_rng(9)
    man = ctx.manifold
    q = man.random_point(rng, 60, box=(np.full(3, -3.0), np.full(3, 3.0)))
    v = man.random_tangent(rng, q, 2.0)
    t = rng.uniform(0.0, ctx.t_final, 60)
    want = evaluate_rows(man, ctx.constraints, ctx.clf, q, v, ctx.ref0, ctx.times(t))
    r0, r1 = ctx.rows(q, v, t), ctx.rows(q, v, t, compiled=True)
    c0, c1 = ctx.cbf_rows(q, v, t), ctx.cbf_rows(q, v, t, compiled=True)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(r0, f), getattr(want, f))  # the default: numpy
        _close(getattr(r1, f), getattr(want, f), f)
        if f in ("g", "h", "phi0", "phi1"):
            _close(getattr(c1, f), getattr(c0, f), f)
        else:
            assert np.isnan(getattr(c1, f)).all() and getattr(c1, f).shape == getattr(c0, f).shape
    # one state, and two leading axes: numpy's shapes
    one, one0 = ctx.rows(q[0], v[0], t[0], compiled=True), ctx.rows(q[0], v[0], t[0])
    two = ctx.rows(
        q.reshape(3, 20, *q.shape[1:]), v.reshape(3, 20, 3), t.reshape(3, 20), compiled=True
    )
    for f in FIELDS:
        assert np.shape(getattr(one, f)) == np.shape(getattr(one0, f)), f
        _close(getattr(one, f), getattr(one0, f), f)
        _close(getattr(two, f).reshape(getattr(r1, f).shape), getattr(r1, f), f)
    a0, a1 = ctx.analyse(q, v, t), ctx.analyse(q, v, t, compiled=True)
    np.testing.assert_array_equal(a0.in_c, a1.in_c)
    _close(a1.margin.margin, a0.margin.margin, "margin")


def _same_report(a, b, where="report"):
    """Keys, strings, counts and verdicts equal; floats to 1e-12 relative (by max(1, |x|))."""
    if isinstance(a, float) or isinstance(b, float):
        assert isinstance(a, int | float) and isinstance(b, int | float), where
        assert a == b or (np.isnan(a) and np.isnan(b)) or abs(a - b) <= 1e-12 * max(1, abs(b)), (
            where,
            a,
            b,
        )
    elif isinstance(b, dict):
        assert isinstance(a, dict) and list(a) == list(b), where
        for k in b:
            _same_report(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, list):
        assert isinstance(a, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_report(x, y, f"{where}[{i}]")
    else:
        assert a == b, (where, a, b)


_TIMINGS = ("elapsed_s", "feasibility_s", "feasibility_samples_per_s", "falsification_s")


@pytest.mark.parametrize("name", ["drone_room", "pendulum_rotating_keepout"])
def test_the_verifiers_compiled_rows_leave_the_report_unchanged(name, monkeypatch):
    """The verifier's draws in C, its samples of D and its worst states take the compiled rows
    (verify/draws.py, singular_set.py, core.py); the report equals the all-numpy one (the
    compiled rows switched off) to 1e-12, and the compiled rows were used."""
    from geocbf_spec.verify.core import verify_spec

    spec = gc.load_spec(ROOT / "specs" / f"{name}.yaml")
    small = dict(samples=2000, seed=5, probes=32, lipschitz_pairs=4, margin_pairs=50)
    calls = []
    real = rows_batch.RowsBatch.rows

    def counted(self, *a, **k):
        calls.append(1)
        return real(self, *a, **k)

    monkeypatch.setattr(rows_batch.RowsBatch, "rows", counted)
    got = json.loads(json.dumps(verify_spec(spec, **small, on_d_samples=200).data))
    assert calls  # the compiled rows ran
    n = len(calls)
    monkeypatch.setattr(VerifyContext, "compiled_rows", property(lambda self: None))
    want = json.loads(json.dumps(verify_spec(spec, **small, on_d_samples=200).data))
    assert len(calls) == n  # all numpy
    for d in (got, want):
        for k in _TIMINGS:
            d["run"].pop(k)
    _same_report(got, want)


def test_an_overflowing_state_takes_numpy_in_evaluate():
    """A finite state whose rows overflow (V = inf): the compiled rows do not conclude it, and
    ``ctrl.evaluate`` returns numpy's rows (inf and NaN where numpy has them)."""
    spec = gc.load_spec(ROOT / "specs" / "paper_fig2_point_mass.yaml")
    ctrl = gc.compile_spec(spec)
    q, v = np.array([0.5, -1.0, 0.2]), np.array([1e200, 0.0, 0.0])
    assert rows_batch.for_controller(ctrl).rows_one(0.3, q, v) is None
    with np.errstate(all="ignore"):
        got = ctrl.evaluate(0.3, q, v)
        want = evaluate_rows(
            ctrl.manifold, ctrl.constraints, ctrl.clf, q, v, ctrl.reference_at(0.3), 0.3
        )
    assert not np.isfinite(got.V)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)


def test_the_fields_are_fresh_disjoint_contiguous_arrays():
    """The fields of a batch are views of one buffer (one allocation): each C-contiguous, of
    numpy's shapes, none overlapping another, and none shared with an earlier call's."""
    spec = gc.load_spec(ROOT / "specs" / "drone_room.yaml")
    ctrl = gc.compile_spec(spec)
    T, Q, V, bad = _states(ctrl, 50, seed=8)
    good = np.setdiff1d(np.arange(len(V)), bad)
    a = evaluate_batch(ctrl, T, Q, V)
    b = evaluate_batch(ctrl, T, Q, V)
    want = _oracle(ctrl, T[good], Q[good], V[good])
    for f in FIELDS:
        x = getattr(a, f)
        assert x.flags.c_contiguous and x.dtype == np.float64, f
        assert x.shape == (len(V), *np.shape(getattr(want, f))[1:]), f
        assert not np.shares_memory(x, getattr(b, f)), f
        for g in FIELDS:
            assert g == f or not np.shares_memory(x, getattr(a, g)), (f, g)
    before = {f: getattr(a, f).copy() for f in FIELDS}
    a.g[...] = -7.0  # writing one field leaves the others (and the other call) alone
    for f in FIELDS:
        if f != "g":
            np.testing.assert_array_equal(getattr(a, f), before[f], err_msg=f)
        np.testing.assert_array_equal(getattr(b, f), before[f], err_msg=f)
